"""The view miss g of the evidence rule (``evidence.view_miss_probability``), measured: how often a
frame that the map says views a true hypothesis' estimate shows no box of the target.

    .venv/bin/python benchmarks/view_miss.py BUNDLE... [--frames-per-target 10] [--seed 0]

For every present target of each bundle's scene, a seeded sample of the frames whose ground truth
shows it stands for a true detection: the box is localised from that view alone, as the rule's
first sighting is (`pipelines.evidence.policy.EvidenceSearchThenDock`), and every other position
whose frames should show that estimate (the rule's own test: in range, inside the view margin,
its cell seen by the visibility cache) is one trial; the trial is a miss when none of those frames
has a box of the target (positions counted once, as the rule counts them). g = misses / trials,
with its 95 % Wilson interval, per scene and pooled; it prints a table, then one JSON line. Tune it
on ../shared/avd and synthetic scenes only (the validation homes are for reporting).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def measure_bundle(bundle: Path, frames_per_target: int, seed: int) -> tuple[str, int, int]:
    """(scene name, misses, trials) of one bundle (the module docstring)."""
    from pipelines.episode.context import EpisodeContext
    from pipelines.episode.detectors.rates import present_targets
    from pipelines.episode.spec import EpisodeSpec
    from pipelines.evidence.hypotheses import Hypothesis
    from pipelines.evidence.policy import EvidenceSearchThenDock
    from pipelines.episode.context import bundle_and_scene

    b, scene = bundle_and_scene(bundle)
    graph = b.pose_graph
    rng = np.random.default_rng(seed)
    misses = trials = 0
    for name, ids in present_targets(scene):
        showing = [im for im in scene.images if any(x.instance_id in ids for x in im.boxes) and im.name in graph.image_names]
        if not showing:
            continue
        ctx = EpisodeContext.load(EpisodeSpec(str(bundle), name, showing[0].name, "pomp", "gt", 100, 0))
        policy = EvidenceSearchThenDock(ctx, replan=True)
        shows = {im.name for im in showing}
        for k in rng.permutation(len(showing))[:frames_per_target]:
            im = showing[int(k)]
            T = ctx.camera_pose(im.name)
            probe = policy._probe(im.name, T, next(x for x in im.boxes if x.instance_id in ids))
            if probe is None:
                continue
            h = Hypothesis(0, probe.xyz_m)
            own = int(graph.position_id[graph.index_of(im.name)])
            outcome: dict[int, bool] = {}
            for pose in range(graph.n_poses):
                pos = int(graph.position_id[pose])
                if pos == own or not policy._should_see(h, pose, ctx.camera_pose(graph.image_names[pose])):
                    continue
                outcome[pos] = outcome.get(pos, False) or graph.image_names[pose] in shows
            misses += sum(1 for v in outcome.values() if not v)
            trials += len(outcome)
    return scene.name, misses, trials


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundles", nargs="+", type=Path, help="map bundles of scenes with ground-truth boxes")
    ap.add_argument("--frames-per-target", type=int, default=10, help="sampled sightings per target (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sample (default 0)")
    args = ap.parse_args()
    from pipelines.episode.detectors.model import wilson_interval

    rows, total_m, total_t = [], 0, 0
    for bundle in args.bundles:
        if not (bundle / "manifest.json").is_file():
            sys.exit(f"benchmarks/view_miss.py: {bundle}: not a map bundle (no manifest.json)")
        name, m, t = measure_bundle(bundle, args.frames_per_target, args.seed)
        rows.append({"scene": name, "misses": m, "trials": t, "g": m / t if t else None, "interval_95": wilson_interval(m, t)})
        total_m, total_t = total_m + m, total_t + t
    pooled = {"scene": "pooled", "misses": total_m, "trials": total_t, "g": total_m / total_t if total_t else None,
              "interval_95": wilson_interval(total_m, total_t)}  # fmt: skip
    print("| scene | positions that should show it | of them silent | g (95 %) |\n|---|---|---|---|")
    for r in rows + [pooled]:
        lo, hi = r["interval_95"]
        g = "–" if r["g"] is None else f"{r['g']:.2f} ({lo:.2f}–{hi:.2f})"
        print(f"| {r['scene']} | {r['trials']} | {r['misses']} | {g} |")
    print(json.dumps({"benchmark": "view_miss", "seed": args.seed, "frames_per_target": args.frames_per_target, "rows": rows + [pooled]}))


if __name__ == "__main__":
    main()
