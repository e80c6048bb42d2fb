"""The scene the evaluation benchmarks run on, wherever they run.

With the real AVD metadata (``POMP_AVD_ROOT``, default ``../shared/avd``) holding Home_003_2 (the
paper's hard scene), its pose-graph bundle and the EAT protocol; without it (a fresh checkout with
no ``../shared``), a synthetic ``hard`` apartment in AVD's format and the AVDB protocol, so every
benchmark runs anywhere. `bench_bundle` says which it used, and the benchmarks print that.

Also the timed runner the evaluation benchmark hands to its workers (`timed_runner`): each episode's
worker pid, and its wall time, appended to the file named by ``POMP_BENCH_TIMINGS``, so a worker's
first episode can be set beside its median one.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

REAL_SCENE = "Home_003_2"
SYNTHETIC_PRESET = "hard"
#: Frame size of the synthetic fallback scene (small: rendering it is part of the benchmark's set-up).
SYNTHETIC_SIZE = (320, 180)
TIMINGS_ENV = "POMP_BENCH_TIMINGS"


@dataclass(frozen=True)
class BenchBundle:
    """The benchmark's bundle, its protocol and a line saying what it is."""

    path: Path
    protocol: str
    description: str


def bench_bundle(work: Path) -> BenchBundle:
    """Home_003_2's pose-graph bundle where the real metadata is, else a synthetic hard scene's
    (built once under `work`)."""
    from mapping.datasets import default_avd_root
    from pipelines.mapbuild.orchestrator import build_map

    root = Path(os.environ["POMP_AVD_ROOT"]) if os.environ.get("POMP_AVD_ROOT") else default_avd_root()
    real = root / REAL_SCENE
    if (real / "annotations.json").is_file():
        bundle, protocol, what = work / "bundles" / REAL_SCENE, "eat", f"real AVD metadata {real} (pose-graph bundle, EAT protocol)"
        if not (bundle / "manifest.json").is_file():
            build_map(real, bundle, source="posegraph", rrd=False, progress=False)
    else:
        from mapping.synthetic import make_scene

        w, h = SYNTHETIC_SIZE
        scene = work / "scenes" / f"synthetic_{SYNTHETIC_PRESET}_{w}x{h}"
        bundle = work / "bundles" / scene.name
        protocol, what = "avdb", f"no real AVD metadata at {root}: synthetic {SYNTHETIC_PRESET} scene {scene} ({w}x{h}, AVDB protocol)"
        if not (scene / "annotations.json").is_file():
            make_scene(scene, SYNTHETIC_PRESET, seed=0, width=w, height=h, force=True)
        if not (bundle / "manifest.json").is_file():
            build_map(scene, bundle, rrd=False, progress=False)
    print(f"benchmark scene: {what}", file=sys.stderr, flush=True)
    return BenchBundle(bundle, protocol, what)


def timed_runner(spec):
    """`pipelines.evaluation.evaluate.default_runner`, recording ``pid wall_seconds`` per episode
    (in the order the worker ran them) to the file ``$POMP_BENCH_TIMINGS`` names."""
    from pipelines.evaluation.evaluate import default_runner

    t = time.perf_counter()
    result = default_runner(spec)
    path = os.environ.get(TIMINGS_ENV)
    if path:
        with open(path, "a") as fh:
            fh.write(f"{os.getpid()} {time.perf_counter() - t:.6f}\n")
    return result


def _warm_up(spec) -> None:
    from pipelines.evaluation.evaluate import default_runner

    default_runner.warm_up(spec)


timed_runner.warm_up = _warm_up  # as default_runner's: the executor warms this process before forking


def first_and_median(path: Path) -> tuple[float, float]:
    """(mean over workers of their first episode's seconds, median episode seconds) of a timings file."""
    import numpy as np

    per: dict[str, list[float]] = {}
    for line in path.read_text().split("\n"):
        if line.strip():
            pid, s = line.split()
            per.setdefault(pid, []).append(float(s))
    firsts = [v[0] for v in per.values()]
    return float(np.mean(firsts)), float(np.median([s for v in per.values() for s in v]))
