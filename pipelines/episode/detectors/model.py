"""The detector model: what one frame's detector output says about the target, as probabilities.

The POMDP's observation is "the detector reports the target in this frame" (a non-empty
``detect`` list). The model of that observation is two numbers per target, both *per frame*:

- ``miss_probability`` = P(no detection reported as the target | the frame shows the target);
- ``false_positive_probability`` = P(at least one detection reported as the target | the frame
  does not show it).

"The frame shows the target" means its ground-truth annotation has a box of one of the target's
instance ids (what a detector can be judged on). The planner's own "the pose sees the target cell"
is the bundle's visibility cache, a geometric stand-in for it; where the two disagree (a cell in
view but unannotated, e.g. hidden behind a box the grid does not know) is a matter of the map,
not of the detector, and stays out of these rates. A detection in a frame that shows the target
counts as a detection whatever box it is on: the observation does not know which box it was.

Every detector says which model it follows (`detector_model`): ``gt`` is exact (0 / 0); a
``noisy:`` detector derives its per-frame rates from its own noise model
(`pipelines.episode.detectors.rates`); ``file:`` and ``torchscript:`` detectors read them from a
model file written by ``pomp-data calibrate-detector`` (``file:PATH,model=M.json``,
`pipelines.episode.detectors.calibrate`), else `UNCALIBRATED` applies: 0 / 0, the paper's
assumption that the detector is right, so an uncalibrated detector is taken at its word exactly
as the planner takes every detector today (no rate guessed for a detector nobody measured) and
its ``source`` says so, for a decision rule to treat it as unknown.

With the evidence rule on (``evidence.enabled``, the default) the episode's planner reads this model
(`planning_model`, in `pipelines.episode.context.EpisodeContext`), and so does the rule
(`pipelines.evidence.model`); under the paper's rule the planner reads ``planner.detector.*``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from common.errors import ConfigError
from planning.config import DetectorModelConfig

#: z of the two-sided 95 % normal quantile (the Wilson interval's).
Z_95 = 1.959963984540054


def wilson_interval(events: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95 % by default); (0, 1) for no trials.

    Wilson (1927): unlike the normal approximation it stays inside [0, 1] and is not empty at 0
    or all events, which calibration meets (a detector that never fires a false positive).
    """
    if trials <= 0:
        return (0.0, 1.0)
    p = events / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class RateEstimate:
    """A measured rate: `events` of `trials` frames.

    Attributes:
        events: frames with the event (a miss, or a false positive), count.
        trials: frames it could happen in (showing the target, or not showing it), count.
    """

    events: int
    trials: int

    def __post_init__(self) -> None:
        if not 0 <= self.events <= self.trials:
            raise ValueError(f"events must be in [0, trials], got {self.events} of {self.trials}")

    @property
    def rate(self) -> float:
        """events / trials, probability (0 without trials)."""
        return self.events / self.trials if self.trials else 0.0

    @property
    def interval_95(self) -> tuple[float, float]:
        """The 95 % Wilson interval of the rate (`wilson_interval`)."""
        return wilson_interval(self.events, self.trials)

    def __add__(self, other: RateEstimate) -> RateEstimate:
        return RateEstimate(self.events + other.events, self.trials + other.trials)

    def to_json(self) -> dict[str, Any]:
        lo, hi = self.interval_95
        return {"events": self.events, "trials": self.trials, "rate": self.rate, "interval_95": [lo, hi]}


@dataclass(frozen=True)
class DetectorModel:
    """A detector's per-frame error probabilities (see the module docstring)."""

    miss_probability: float = 0.0
    """P(no detection reported as the target | the frame shows the target), probability."""
    false_positive_probability: float = 0.0
    """P(a detection reported as the target | the frame does not show it), probability."""
    contradiction_likelihood: float | None = None
    """P(a frame that has the target's place in view shows another object's box over it instead |
    the target is there), probability; the likelihood, under a true hypothesis, of the frame that
    `pipelines.evidence.model` counts against it (under a false one, the
    other object is what stands there, so it is near 1). None: not modelled. No rule reads it
    yet; only detectors that report other objects (``detect_others``: ``gt``, ``noisy:``) can
    produce such frames at all."""
    source: str = "exact"
    """Where the rates come from: ``exact`` (``gt``), ``declared:...`` (a ``noisy:`` detector's
    own noise model), ``calibrated:<sha256 prefix>`` (a model file), ``default:uncalibrated``."""
    miss_estimate: RateEstimate | None = None
    """For calibrated rates, the frames behind `miss_probability`; else None."""
    false_positive_estimate: RateEstimate | None = None
    """For calibrated rates, the frames behind `false_positive_probability`; else None."""

    def __post_init__(self) -> None:
        for name in ("miss_probability", "false_positive_probability", "contradiction_likelihood"):
            p = getattr(self, name)
            if p is not None and not (math.isfinite(p) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name} must lie in [0, 1], got {p}")

    def to_json(self) -> dict[str, Any]:
        """The rates (and samples, where measured) as plain data: a model file's rate block."""
        out: dict[str, Any] = {"miss_probability": self.miss_probability, "false_positive_probability": self.false_positive_probability,
                               "contradiction_likelihood": self.contradiction_likelihood}  # fmt: skip
        if self.miss_estimate is not None and self.false_positive_estimate is not None:
            out["samples"] = {"miss": self.miss_estimate.to_json(), "false_positive": self.false_positive_estimate.to_json()}
        return out


#: The ``gt`` detector's model (and any detector known to be exact).
EXACT = DetectorModel(0.0, 0.0, None, "exact")
#: The model of a ``file:`` or ``torchscript:`` detector without a model file (the module docstring says why 0 / 0).
UNCALIBRATED = DetectorModel(0.0, 0.0, None, "default:uncalibrated")


def measured_model(miss: RateEstimate, false_positive: RateEstimate, source: str) -> DetectorModel:
    """A model from measured frame counts (rates = events / trials)."""
    return DetectorModel(miss.rate, false_positive.rate, None, source, miss, false_positive)


def detector_model(detector: Any, target_ids: frozenset[int] | None = None) -> DetectorModel:
    """The model a detector declares: for the target `target_ids` (``model_for``), or pooled over
    its scene's present instances (``model``) when None; `UNCALIBRATED` for a detector that
    declares none (an outside one)."""
    if target_ids is not None and hasattr(detector, "model_for"):
        return detector.model_for(frozenset(target_ids))
    model = getattr(detector, "model", None)
    return model if isinstance(model, DetectorModel) else UNCALIBRATED


def planner_detector_config(model: DetectorModel) -> DetectorModelConfig:
    """The planner's form of a model (``planner.detector.*``, `planning.config.DetectorModelConfig`).

    That config needs each rate below 1 and their sum below 1 (else a detection carries no
    information); a model outside that raises `ConfigError` naming its rates and source.
    """
    m, f = model.miss_probability, model.false_positive_probability
    if m >= 1.0 or f >= 1.0 or m + f >= 1.0:
        raise ConfigError(f"detector model ({model.source}): miss {m:.3f} + false positive {f:.3f} >= 1, so its detections carry no "
                          "information about the target")  # fmt: skip
    return DetectorModelConfig(miss_probability=m, false_positive_probability=f)


#: The largest false-positive rate, and the largest miss + false-positive sum, `planning_model`
#: gives the planner, probabilities: just inside `planning.config.DetectorModelConfig`'s bounds.
MAX_PLANNING_FALSE_POSITIVE = 0.9
MAX_PLANNING_ERROR_SUM = 0.999


def planning_model(model: DetectorModel) -> DetectorModelConfig:
    """`planner_detector_config` of a model held inside the planner's bounds: a sweep's 100 %
    misses (its detections carry no information) becomes a miss rate just below, so the planner
    still runs and learns almost nothing from a frame, instead of the episode failing."""
    f = min(model.false_positive_probability, MAX_PLANNING_FALSE_POSITIVE)
    m = min(model.miss_probability, MAX_PLANNING_ERROR_SUM - f)
    return planner_detector_config(replace(model, miss_probability=m, false_positive_probability=f))
