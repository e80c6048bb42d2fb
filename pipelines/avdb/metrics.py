"""Per-episode metrics of the AVD benchmark (``metrics.json``) and their summary over episodes.

Definitions follow AVD's evaluator (``AOS_eval.py`` of AVDB_evaluation; units: moves):

- ``trajectory``: the pose after every action, the start first; one entry per action, so a
  blocked move (AVD's empty move pointer: the agent stays) still counts as a move.
- ``path_length``: actions taken = ``len(trajectory) - 1`` (the length of the path AVD replays).
- ``shortest_path_length``: fewest moves from the start to the nearest image of the success set;
  ``closest_path_length``: to the closest one (`pipelines.avdb.success_set.shortest_paths`:
  AVD's ``shortest_path_lengths.json`` where it lists the start, else breadth-first); -1 if none
  is reachable.
- ``success``: the *avdb* criterion, AVD's: the final image is in the success set.
- ``eat_success``: the *eat* criterion, EAT's (Schmid et al. 2019): in the final frame the agent's
  proposed target box (the detector's best box there) overlaps a ground-truth box of the target
  with IoU > `EAT_IOU_THRESHOLD`; no success set is involved.
- ``spl_ratio``: on avdb success, ``shortest_path_length / path_length`` (1.0 when the start is in
  the success set and no move was taken); 0.0 otherwise.
- ``detected_at_step``: first step whose frame the detector reported the target in; -1 if never.
- ``planning_step_seconds``: mean planner wall time over the steps that planned, seconds
  (0.0 if none did). Measured, so it differs between runs: by the toolkit's rule, exactly the
  fields whose names end in ``_seconds`` are measurements, every other field of ``metrics.json``,
  ``episodes.csv`` and ``results.json`` is the same for the same command.

Summary (the paper's Table 1), the one implementation behind ``results.json``, ``table.md`` and
``sweep.csv``, under a success criterion (`CRITERIA`): SR = successes / episodes; APL = mean path
length over successes; ASPPL = mean over successes of ``shortest_path_length / path_length``, with
its population standard deviation, and ``asppl_closest`` the same with ``closest_path_length``
(AVD's ``closest_dests`` variant). Under *eat* there is no ASPPL (None): EAT defines no shortest
path, and the avdb one is to a success set an EAT success need not reach (its ratio can exceed 1).
APL and ASPPL are None without successes. The mean over
scenes (the table's *Avg.* column) is the unweighted mean of the per-scene values, skipping scenes
where a value is None; its counts are totals.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

#: The success criteria: ``avdb`` (AVD's success set, the default) and ``eat`` (EAT's IoU rule).
CRITERIA = ("avdb", "eat")
#: EAT's IoU threshold between the proposed box and a ground-truth box of the target.
EAT_IOU_THRESHOLD = 0.3


def box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """IoU of two boxes ``(xmin, ymin, xmax, ymax)`` with inclusive pixel corners (AVD's boxes)."""
    ix = min(a[2], b[2]) - max(a[0], b[0]) + 1
    iy = min(a[3], b[3]) - max(a[1], b[1]) + 1
    if ix <= 0 or iy <= 0:
        return 0.0
    inter = ix * iy
    area = lambda r: (r[2] - r[0] + 1) * (r[3] - r[1] + 1)  # noqa: E731
    return float(inter / (area(a) + area(b) - inter))


def eat_succeeds(proposed: Sequence[float] | None, truth: Iterable[Sequence[float]]) -> bool:
    """EAT's rule: the proposed box overlaps some ground-truth box of the target with IoU > 0.3."""
    return proposed is not None and any(box_iou(proposed, t) > EAT_IOU_THRESHOLD for t in truth)


def _ratio(shortest: int, path_length: int) -> float:
    return 1.0 if path_length == 0 else max(0, int(shortest)) / path_length


@dataclass(frozen=True)
class EpisodeMetrics:
    """The metrics of one episode (see the module docstring for each definition)."""

    success: bool
    eat_success: bool
    path_length: int
    shortest_path_length: int
    closest_path_length: int
    spl_ratio: float
    detected_at_step: int
    planning_step_seconds: float

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict, the first keys of ``metrics.json``."""
        return asdict(self)

    def succeeded(self, criterion: str = "avdb") -> bool:
        """Success under a criterion of `CRITERIA`."""
        return self.success if criterion == "avdb" else self.eat_success

    @classmethod
    def from_row(cls, row: Mapping[str, Any]) -> "EpisodeMetrics":
        """The metrics of an episodes.csv row (values may be the file's strings)."""
        return cls(
            success=bool(int(row["success"])),
            eat_success=bool(int(row["eat_success"])),
            path_length=int(row["path_length"]),
            shortest_path_length=int(row["shortest_path_length"]),
            closest_path_length=int(row["closest_path_length"]),
            spl_ratio=float(row["spl_ratio"]),
            detected_at_step=int(row["detected_at_step"]),
            planning_step_seconds=float(row["planning_step_seconds"]),
        )


def compute_metrics(
    trajectory: Sequence[int],
    success_poses: Collection[int],
    shortest_path_length: int,
    detected_at_step: int | None,
    planning_seconds: Iterable[float] | float,
    closest_path_length: int | None = None,
    eat_success: bool = False,
) -> EpisodeMetrics:
    """Metrics of an episode.

    Args:
        trajectory: pose indices, the start first, then the pose after each action.
        success_poses: pose indices of the success set's images.
        shortest_path_length: moves from the start to the nearest success pose, -1 if unreachable.
        detected_at_step: first step with a detection; None or -1 if never.
        planning_seconds: per-step planner wall times (seconds), or their mean already.
        closest_path_length: moves to the closest success pose (default: `shortest_path_length`).
        eat_success: whether EAT's criterion holds at the final frame (`eat_succeeds`).
    """
    if len(trajectory) == 0:
        raise ValueError("trajectory must hold at least the start pose")
    dest = {int(d) for d in success_poses}
    path_length = len(trajectory) - 1
    success = int(trajectory[-1]) in dest
    if isinstance(planning_seconds, (int, float)):
        per_step = float(planning_seconds)
    else:
        times = [float(t) for t in planning_seconds]
        per_step = math.fsum(times) / len(times) if times else 0.0
    return EpisodeMetrics(
        success=bool(success),
        eat_success=bool(eat_success),
        path_length=int(path_length),
        shortest_path_length=int(shortest_path_length),
        closest_path_length=int(shortest_path_length if closest_path_length is None else closest_path_length),
        spl_ratio=float(_ratio(shortest_path_length, path_length) if success else 0.0),
        detected_at_step=-1 if detected_at_step is None else int(detected_at_step),
        planning_step_seconds=per_step,
    )


def _rounded(x: float | None, digits: int = 4) -> float | None:
    return None if x is None else round(float(x), digits)


@dataclass(frozen=True)
class MetricsSummary:
    """Benchmark summary over episodes, as `results.json`, `table.md` and `sweep.csv` report it.

    Attributes:
        n_episodes: number of episodes.
        n_success: number of successes.
        sr: success rate in [0, 1]; None without episodes.
        apl: mean path length (moves) over successes; None without successes.
        asppl: mean ``shortest / path length`` over successes; None without successes.
        asppl_std: population standard deviation of that ratio over successes; None without successes.
        asppl_closest: mean ``closest / path length`` over successes; None without successes.
    """

    n_episodes: int
    n_success: int
    sr: float | None
    apl: float | None
    asppl: float | None
    asppl_std: float | None
    asppl_closest: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The rates and lengths rounded to 4 decimals, then the counts (the report's keys)."""
        return {
            "sr": _rounded(self.sr),
            "apl": _rounded(self.apl),
            "asppl": _rounded(self.asppl),
            "asppl_std": _rounded(self.asppl_std),
            "asppl_closest": _rounded(self.asppl_closest),
            "n_episodes": self.n_episodes,
            "n_success": self.n_success,
        }


def _mean(xs: Sequence[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def summarise(metrics: Iterable[EpisodeMetrics], criterion: str = "avdb") -> MetricsSummary:
    """Success rate, mean path length and ASPPL (with its std, and the closest variant) over
    episodes, under `criterion` (one of `CRITERIA`)."""
    if criterion not in CRITERIA:
        raise ValueError(f"success criterion {criterion!r} is not one of {CRITERIA}")
    ms = list(metrics)
    wins = [m for m in ms if m.succeeded(criterion)]
    n = len(ms)
    lengths = [float(m.path_length) for m in wins]
    ratios = [m.spl_ratio for m in wins] if criterion == "avdb" else []
    mean = _mean(ratios)
    std = math.sqrt(sum((x - mean) ** 2 for x in ratios) / len(ratios)) if ratios else None
    closest = [_ratio(m.closest_path_length, m.path_length) for m in wins] if criterion == "avdb" else []
    return MetricsSummary(
        n_episodes=n,
        n_success=len(wins),
        sr=len(wins) / n if n else None,
        apl=_mean(lengths),
        asppl=mean,
        asppl_std=std,
        asppl_closest=_mean(closest),
    )


def summarise_rows(rows: Sequence[Mapping[str, Any]], criterion: str = "avdb") -> dict[str, Any]:
    """`summarise` over episodes.csv rows (values may be the file's strings), as the report's dict."""
    return summarise((EpisodeMetrics.from_row(r) for r in rows), criterion).to_dict()


def mean_over_scenes(per_scene: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Unweighted mean of per-scene summary dicts (None values skipped); counts summed."""
    out: dict[str, Any] = {}
    for key in ("sr", "apl", "asppl", "asppl_std", "asppl_closest"):
        vals = [m[key] for m in per_scene if m.get(key) is not None]
        out[key] = _rounded(sum(vals) / len(vals)) if vals else None
    out["n_episodes"] = sum(int(m.get("n_episodes", 0)) for m in per_scene)
    out["n_success"] = sum(int(m.get("n_success", 0)) for m in per_scene)
    out["n_scenes"] = len(per_scene)
    return out
