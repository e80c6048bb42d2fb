"""Benchmark of `pomp-eval`: episodes per second for the ``eat`` protocol on Home_003_2 (the hard
scene; without the real metadata, a synthetic hard scene under ``avdb``: `_bench_scene`), method
pomp at default settings, ground-truth detector, with 1 worker and with all workers, and a worker's
first episode against its median one (``first_episode_s``, ``median_episode_s``).

    .venv/bin/python benchmarks/eval.py [--episodes 16] [--workers N] [--work out/bench_eval]

Builds the pose-graph bundle of Home_003_2 from the real AVD metadata (``POMP_AVD_ROOT``, default
../shared/avd; or the synthetic scene) once under ``--work``, warms the JIT caches with one episode, then runs the same seeded
sample of episodes twice into fresh report directories: with one worker (episodes in this process)
and with ``--workers`` spawned worker processes (default: all cores; each worker pays its own
imports and JIT-cache loads, which is what a user pays). It checks that both runs wrote the same
episodes (all columns but the wall-clock ones). The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _rows(path: Path) -> list[dict[str, str]]:
    from pipelines.evaluation.episode_store import TIMING_COLUMNS

    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in csv.DictReader(path.open())]


def main() -> None:
    from _bench_scene import TIMINGS_ENV, bench_bundle, first_and_median, timed_runner

    from pipelines.episode.spec import EpisodeSpec
    from pipelines.evaluation.evaluate import default_runner, evaluate
    from pipelines.evaluation.executors import default_workers
    from pipelines.evaluation.protocols import protocol_episodes, scene_info

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=16, help="episodes of the protocol's list (seeded sample)")
    ap.add_argument("--workers", type=int, default=default_workers(), help="workers of the parallel run (default: all cores)")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_eval", help="where the bundle is built and kept")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    scene = bench_bundle(args.work)
    info = scene_info(scene.path)
    first = protocol_episodes(scene.protocol, info)[0]
    t = time.perf_counter()
    default_runner(EpisodeSpec(info.bundle_dir, first.target, first.start_image, "pomp", "gt", 125, 0))
    warm_s = time.perf_counter() - t

    timings = {}
    with tempfile.TemporaryDirectory(prefix="bench_eval_") as tmp:
        for label, workers in (("1", 1), ("all", args.workers)):
            out = Path(tmp) / label
            times = Path(tmp) / f"{label}.timings"
            os.environ[TIMINGS_ENV] = str(times)  # the spawned workers inherit it
            t = time.perf_counter()
            res = evaluate([scene.path], scene.protocol, out, methods=("pomp",), episodes=args.episodes, workers=workers, seed=args.seed,
                           progress=False, rrd=False, runner=timed_runner)  # fmt: skip
            timings[label] = (time.perf_counter() - t, res.n_run, _rows(out / "episodes.csv"), res.results["mean"]["pomp"], first_and_median(times))
            print(f"{workers} worker(s): {res.n_run} episodes in {timings[label][0]:.1f} s", file=sys.stderr)
    s1, n1, rows1, m1, _ = timings["1"]
    sa, na, rows_a, _, (first_s, median_s) = timings["all"]
    eps1, epsa = n1 / s1, na / sa
    print(json.dumps({
        "benchmark": f"pomp-eval {scene.protocol} {info.scene} pomp gt",
        "scene": scene.description,
        "episodes": n1,
        "workers": args.workers,
        "episodes_per_s_1_worker": round(eps1, 4),
        "episodes_per_s_all_workers": round(epsa, 4),
        "scaling": round(epsa / eps1, 3),
        "seconds_1_worker": round(s1, 2),
        "seconds_all_workers": round(sa, 2),
        "warmup_episode_s": round(warm_s, 2),
        "first_episode_s": round(first_s, 3),
        "median_episode_s": round(median_s, 3),
        "first_over_median": round(first_s / median_s, 3),
        "same_episodes": rows1 == rows_a,
        "sr": m1["sr"],
        "apl": m1["apl"],
    }))


if __name__ == "__main__":
    main()
