"""The episodes of an evaluation: the protocol's (scene, target, start) triples crossed with the
methods and, with a sweep, the detector ratios of each sweep kind.

Every episode's seed is derived from the user's seed and the triple (not the method or ratio), so
the methods meet the same random draws where they can. A sweep's detector (the paper's exact
counts) is seeded by the user's seed alone: its noisy scene is drawn per (scene, target, seed), so
every start of a target meets the same one. Ratio 0 is the same noise-free detector for every
kind, so a sweep over both kinds (the paper's Figure 4 in one report) plans it once, under the
first kind; `in_sweep` says which episodes stand for a (kind, ratio) point.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from common.errors import ConfigError, DataError, PompError
from pipelines.episode.detectors.noisy import NOISE_MODELS
from pipelines.episode.detectors.parse import parse_detector_spec
from pipelines.episode.registry import method
from pipelines.episode.registry import names as method_names
from pipelines.episode.spec import EpisodeSpec
from pipelines.evaluation.config import SWEEPS, EvalConfig
from pipelines.evaluation.protocols import PROTOCOLS, ProtocolEpisode, SceneInfo, derive_seed, eat_list_digest, protocol_episodes, sample_episodes


@dataclass(frozen=True)
class PlannedEpisode:
    """An episode of the evaluation and where it reports."""

    spec: EpisodeSpec
    scene: str
    difficulty: str
    ratio: float | None = None
    kind: str | None = None
    """The sweep kind (`SWEEPS`) it was planned under, None without a sweep."""
    eat_list: str | None = None
    """`pipelines.evaluation.protocols.eat_list_digest` of the EAT list rows it was read from
    (``eat`` protocol), part of its provenance; None otherwise."""

    def sort_key(self) -> tuple:
        s = self.spec
        kind = -1 if self.kind is None else SWEEPS.index(self.kind)
        return (self.scene, kind, -1.0 if self.ratio is None else self.ratio, s.method, s.target, s.start_image, s.detector, s.seed, s.key())


def sweep_kinds(sweep: str | None) -> tuple[str, ...]:
    """The kinds of a ``--sweep`` value, in `SWEEPS` order: one kind, or several comma-separated
    (``missing,false-positive``: both rows of the paper's Figure 4); () for None."""
    if sweep is None:
        return ()
    kinds = [k.strip() for k in sweep.split(",")]
    bad = [k for k in kinds if k not in SWEEPS]
    if bad or not kinds:
        raise PompError(f"sweep {bad[0] if bad else sweep!r} is not one of {SWEEPS} (several may be given, comma-separated)")
    if len(set(kinds)) != len(kinds):
        raise PompError(f"sweep {sweep!r} names a kind twice")
    return tuple(k for k in SWEEPS if k in kinds)


def canonical_sweep(sweep: str | None) -> str | None:
    """`sweep` with its kinds in `SWEEPS` order (so ``false-positive,missing`` is the same experiment)."""
    return ",".join(sweep_kinds(sweep)) or None


def in_sweep(p: PlannedEpisode, kind: str, ratio: float) -> bool:
    """Whether `p` is an episode of the sweep point (`kind`, `ratio`): planned there, or at ratio 0,
    which is the same noise-free detector for every kind and planned once."""
    return p.ratio == ratio and (p.kind == kind or ratio == 0.0)


def sweep_noise_model(detector: str) -> str:
    """The noise model (`pipelines.episode.detectors.NOISE_MODELS`) a sweep over `detector` applies:
    ``counts`` (the paper's definition) for ``gt``, else the ``model=`` of a ``noisy:`` spec without
    misses or false positives of its own (``noisy:model=per-box``); anything else is refused."""
    if detector == "gt":
        return NOISE_MODELS[0]
    try:
        d = parse_detector_spec(detector)
    except ConfigError as exc:
        raise PompError(f"--sweep: {exc}") from None
    if d.kind != "noisy" or d.options["miss"] or d.options["fp"]:
        raise PompError("--sweep corrupts the ground-truth detector (noisy:...); --detector must be gt (the paper's exact counts) "
                        f"or noisy:model=per-box (independent per-box noise), got {detector!r}")
    return str(d.options["model"])


def sweep_declare(detector: str) -> float:
    """The ``declare=F`` of a sweep's base detector (1 for ``gt``): its sweep points declare rates F
    times their noise model's (a mis-specified detector model, `pipelines.episode.detectors.noisy`)."""
    return 1.0 if detector == "gt" else float(parse_detector_spec(detector).options.get("declare", 1.0))


def sweep_detector(kind: str, ratio: float, seed: int, model: str = NOISE_MODELS[0], declare: float = 1.0) -> str:
    """Detector spec of a sweep point: ground truth with `ratio` missed detections or false positives
    under the noise `model` (``counts``: exactly ratio × N boxes per target; ``per-box``), declaring
    `declare` times its rates."""
    miss, fp = (ratio, 0.0) if kind == "missing" else (0.0, ratio)
    spec = f"noisy:miss={miss:g},fp={fp:g},seed={seed}"
    spec = spec if model == NOISE_MODELS[0] else f"{spec},model={model}"
    return spec if declare == 1.0 else f"{spec},declare={declare:g}"


def plan_episodes(
    infos: Sequence[SceneInfo],
    protocol: str,
    methods: Sequence[str],
    detector: str = "gt",
    sweep: str | None = None,
    episodes: int | None = None,
    seed: int = 0,
    config: EvalConfig = EvalConfig(),
) -> list[PlannedEpisode]:
    """The evaluation's episodes, in report order."""
    if protocol not in PROTOCOLS:
        raise PompError(f"protocol {protocol!r} is not one of {PROTOCOLS}")
    if not methods:
        raise PompError(f"method '' is not one of {list(method_names())}")
    for m in methods:
        method(m)  # an outside policy's address is loaded here; a PompError says why not
    twice = sorted({m for m in methods if list(methods).count(m) > 1})
    if twice:
        raise PompError(f"--methods names {twice[0]!r} twice")
    kinds = sweep_kinds(sweep)
    model = sweep_noise_model(detector) if kinds else None
    declare = sweep_declare(detector) if kinds else 1.0
    names = [i.scene for i in infos]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise PompError(f"scene {dup[0]!r} is given by more than one bundle")
    by_scene = {i.scene: i for i in infos}
    eat_lists = {i.scene: eat_list_digest(i, config.protocol) for i in infos} if protocol == "eat" else {}
    triples: list[ProtocolEpisode] = []
    for info in infos:
        eps = protocol_episodes(protocol, info, config.protocol, seed)
        if not eps:
            raise DataError(f"{info.bundle_dir}: protocol {protocol!r} has no episodes for scene {info.scene!r}")
        triples += eps
    triples = sample_episodes(triples, episodes, seed)
    max_steps = config.protocol.max_steps(protocol)
    points: list[tuple[str | None, float | None]] = [(None, None)]
    if kinds:  # ratio 0 is the same detector for every kind: planned once, under the first
        points = [(k, r) for i, k in enumerate(kinds) for r in config.sweep.ratios if not (i and r == 0.0)]
    plan, settings = [], config.episode
    for t in triples:
        info = by_scene[t.scene]
        ep_seed = derive_seed(seed, "episode", t.scene, t.target, t.start_image)
        for kind, ratio in points:
            # counts: one noisy scene per (scene, target, seed), whatever the start; per-box: per episode
            det = detector if kind is None or ratio is None else sweep_detector(kind, ratio, seed if model == NOISE_MODELS[0] else ep_seed, model or "", declare)
            for m in methods:
                spec = EpisodeSpec(info.bundle_dir, t.target, t.start_image, m, det, max_steps, ep_seed, settings)
                plan.append(PlannedEpisode(spec, info.scene, info.difficulty, ratio, kind, eat_lists.get(info.scene)))
    return sorted(plan, key=PlannedEpisode.sort_key)
