"""Benchmark of ``pomp-online``: planning time per search step, the map and belief update included,
at 1024 simulations, on Home_003_2 (the hard scene, >= 1500 poses), ground-truth detector, EAT
episodes; ``pomp`` (the full map) on the same episodes alongside.

    .venv/bin/python benchmarks/online.py [--episodes 12] [--work out/bench_eval]

Builds the pose-graph bundle of Home_003_2 from the real AVD metadata (``POMP_AVD_ROOT``; without
it a synthetic hard scene, `_bench_scene`) once under
``--work`` (the same place as benchmarks/eval.py), warms the JIT caches with one episode, then plays
a seeded sample of the EAT list with each method in this process. A ``pomp-online`` step's time is
its `Decision.planning_seconds`: the map update and belief update of the frame that led to the
step, the predicted views of the known poses, the planner's construction on the known subgraph and
its 1024 simulations. The last line printed is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def step_times(episodes, bundle: str, method: str) -> tuple[list[float], int]:
    """Search-step planning times (seconds) over the episodes, and their successes."""
    from pipelines.episode.runner import play_episode
    from pipelines.episode.spec import EpisodeSpec

    times, wins = [], 0
    for ep in episodes:
        played = play_episode(EpisodeSpec(bundle, ep.target, ep.start_image, method, "gt", 125, 0))
        times += [s.planning_seconds for s in played.steps if s.phase == "search" and s.action is not None]
        wins += int(played.result.metrics.success)
    return times, wins


def main() -> None:
    from _bench_scene import bench_bundle

    from mapping.bundle import load_bundle
    from pipelines.evaluation.protocols import protocol_episodes, sample_episodes, scene_info

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12, help="episodes of the EAT list (seeded sample)")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_eval", help="where the bundle is built and kept")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    scene = bench_bundle(args.work)
    bundle = scene.path
    info = scene_info(bundle)
    episodes = sample_episodes(protocol_episodes(scene.protocol, info), args.episodes, args.seed)
    n_poses = load_bundle(bundle).pose_graph.n_poses
    step_times(episodes[:1], info.bundle_dir, "pomp-online")  # JIT caches
    out = {"scene": info.scene, "scene_source": scene.description, "n_poses": n_poses, "episodes": len(episodes), "simulations": 1024}
    for method in ("pomp", "pomp-online"):
        t0 = time.perf_counter()
        times, wins = step_times(episodes, info.bundle_dir, method)
        ms = np.asarray(times) * 1e3
        out[method] = {"steps": int(ms.size), "ms_per_step_mean": round(float(ms.mean()), 3), "ms_per_step_median": round(float(np.median(ms)), 3),
                       "ms_per_step_p90": round(float(np.percentile(ms, 90)), 3), "successes": wins, "wall_s": round(time.perf_counter() - t0, 2)}  # fmt: skip
        print(f"{method}: {out[method]}", file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
