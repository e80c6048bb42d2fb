"""Benchmark of the RGB-D pipeline on realistic sensors: ideal vs Kinect v2 synthetic scenes, and
the pose-graph-only map of the same scenes.

    .venv/bin/python benchmarks/sensors.py [--presets easy,medium,hard] [--seed 0] [--episodes 0]
        [--resolution 320x180] [--work out/bench_sensors] [--workers 1]

For each preset, at one seed: the ``ideal`` and the ``kinect`` scene (`pomp-make-scene --sensor`,
under ``--work/<sensor>/`` with the same folder name, so both get the same scene name and hence the
same episode sample and seeds; reused when its ground_truth/scene.json matches), the default
``rgbd`` bundle of each, and the ``posegraph`` bundle of the kinect scene (its COLMAP-like poses;
docking there still localises from the scene's depth frames, so that row shows what the
reconstructed grid buys). Per bundle:

- map quality against the scene's ground truth (the manifest's ``quality``: occlusion IoU,
  candidate precision / recall, visibility F1; `mapping.quality`), and the error of the bundle's
  camera poses (refined by the build's ``refine`` stage where it applied) against the exact ones;
- docking localisation error: every ground-truth box of a target in every frame, localised on its
  own by `docking.localiser.TargetLocaliser` (a fresh one per box: the first detection of an
  episode) with the bundle's camera pose of the frame (what docking uses), distance from the estimate to the object's true centre (ground_truth/objects.json),
  median and 90th percentile in metres, and how many boxes each estimate of the chain took;
- POMP under the ``avdb`` protocol with the gt detector: ``pomp-eval BUNDLE --protocol avdb
  --methods pomp [--episodes N]`` (default: every AVDB start, 10 per target), SR / APL / ASPPL
  from its results.json; for the two rgbd bundles also with docking's depth view check off
  (``--set docking.view_check_radius_m=0``: the rows ``... no view check``).

A table per preset is printed; the last line is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

QUALITY_KEYS = ("occlusion_iou", "candidate_precision", "candidate_recall", "visibility_f1")


def scene_matches(scene: Path, preset: str, seed: int, size: tuple[int, int], sensor: str) -> bool:
    """Whether `scene` is a finished synthetic scene of these arguments (so it can be reused)."""
    try:
        sj = json.loads((scene / "ground_truth" / "scene.json").read_text())
    except (OSError, ValueError):
        return False
    return (
        sj.get("preset") == preset and sj.get("seed") == seed and tuple(sj.get("image_size", ())) == size
        and sj.get("sensor", {}).get("name", "ideal") == sensor
    )


def make_scene_once(work: Path, preset: str, seed: int, size: tuple[int, int], sensor: str) -> tuple[Path, float]:
    """The scene folder (made unless a matching one is there) and the seconds spent making it."""
    from mapping.synthetic import make_scene

    scene = work / sensor / f"{preset}_s{seed}_{size[0]}x{size[1]}"
    if scene_matches(scene, preset, seed, size, sensor):
        return scene, 0.0
    t0 = time.perf_counter()
    make_scene(scene, preset, seed, size[0], size[1], force=True, sensor=sensor)
    return scene, time.perf_counter() - t0


def build(scene: Path, bundle: Path, source: str) -> dict:
    """Build (or reuse, via the stage cache) a bundle; its quality block and floor."""
    from pipelines.mapbuild.orchestrator import build_map

    t0 = time.perf_counter()
    build_map(scene, bundle, source=source, rrd=False)
    manifest = json.loads((bundle / "manifest.json").read_text())
    out = {k: manifest["quality"][k] for k in QUALITY_KEYS}
    rec = manifest["stages"].get("reconstruct", {}).get("info", {})
    out.update(floor_z_m=rec.get("floor_z_m"), floor_source=rec.get("floor_source"), build_s=round(time.perf_counter() - t0, 1))
    out.update(pose_errors(scene, bundle), pose_refined=manifest["stages"].get("refine", {}).get("info", {}).get("applied", False))
    return out


def pose_errors(scene: Path, bundle: Path) -> dict:
    """Median and 90th-percentile error of the bundle's camera centres against the exact poses
    (ground_truth/poses.json), metres, and median yaw error, degrees."""
    from mapping.bundle import load_bundle

    b = load_bundle(bundle)
    exact = json.loads((scene / "ground_truth" / "poses.json").read_text())
    T_true = np.stack([np.asarray(exact[n]["T_world_cam"], dtype=np.float64) for n in b.pose_graph.image_names])
    T = b.camera_poses
    err = np.linalg.norm(T[:, :3, 3] - T_true[:, :3, 3], axis=1)
    yaw = np.arctan2(T[:, 1, 2], T[:, 0, 2]) - np.arctan2(T_true[:, 1, 2], T_true[:, 0, 2])
    return {
        "pose_median_m": round(float(np.median(err)), 4), "pose_p90_m": round(float(np.percentile(err, 90)), 4),
        "yaw_median_deg": round(float(np.degrees(np.median(np.abs(np.angle(np.exp(1j * yaw)))))), 3),
    }


def localisation_errors(scene_dir: Path, bundle_dir: Path) -> dict:
    """Errors of single-box localisation against the true object centres (see the module docstring)."""
    from docking.localiser import TargetLocaliser
    from mapping.avd import load_scene
    from mapping.bundle import load_bundle

    scene, bundle = load_scene(scene_dir), load_bundle(bundle_dir)
    centres = {o["id"]: np.asarray(o["centre_m"], dtype=np.float64) for o in json.loads((scene_dir / "ground_truth" / "objects.json").read_text())}
    frame: dict[str, np.ndarray] = {}

    def depth_of(name: str) -> np.ndarray:
        if name not in frame:
            frame.clear()
            frame[name] = scene.load_depth_m(name)
        return frame[name]

    errors, used = [], Counter()
    for im in scene.images:
        # The pose docking uses: the bundle's (refined when the build refined the poses).
        T_world_cam = bundle.camera_poses[bundle.pose_graph.index_of(im.name)]
        for box in im.boxes:
            if box.instance_id not in centres:
                continue
            found = TargetLocaliser(scene.intrinsics, bundle.grid, bundle.visibility_range_m[1], depth_of).localise(im.name, T_world_cam, box)
            used[found.estimate if found is not None else "none"] += 1
            if found is not None:
                errors.append(float(np.linalg.norm(found.xyz_m - centres[box.instance_id])))
    e = np.asarray(errors)
    return {
        "loc_median_m": round(float(np.median(e)), 4) if e.size else None,
        "loc_p90_m": round(float(np.percentile(e, 90)), 4) if e.size else None,
        "loc_boxes": int(sum(used.values())),
        "loc_estimates": dict(sorted(used.items())),
    }


#: pomp-eval's override that turns docking's depth view check off (no pose is near enough to check).
NO_VIEW_CHECK = "docking.view_check_radius_m=0"


def pomp_eval(bundle: Path, report: Path, episodes: int, seed: int, workers: int, overrides: tuple[str, ...] = ()) -> dict:
    """SR / APL / ASPPL of POMP under the avdb protocol with the gt detector (`pomp-eval`); `episodes`
    0 runs every start of the protocol."""
    # The checkout's own venv, else the one running this script (a git worktree sharing a venv).
    exe = ROOT / ".venv" / "bin" / "pomp-eval"
    exe = exe if exe.is_file() else Path(sys.executable).parent / "pomp-eval"
    cmd = [
        str(exe), str(bundle), "--protocol", "avdb", "--methods", "pomp",
        "--seed", str(seed), "--workers", str(workers), "--no-rrd", "--no-progress", "--restart", "-o", str(report),
    ]
    cmd += ["--episodes", str(episodes)] if episodes > 0 else []
    for o in overrides:
        cmd += ["--set", o]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"pomp-eval failed on {bundle}: {(done.stderr or done.stdout).strip().splitlines()[-1:]}")
    results = json.loads((report / "results.json").read_text())
    m = next(iter(results["scenes"].values()))["methods"]["pomp"]
    return {"sr": m["sr"], "apl": m["apl"], "asppl": m["asppl"], "episodes": m["n_episodes"], "eval_s": round(time.perf_counter() - t0, 1)}


def _fmt(v) -> str:
    if v is None:
        return "—"
    return f"{v:.3f}" if isinstance(v, float) else str(v)


def table(preset: str, rows: dict[str, dict]) -> str:
    """Markdown table of one preset's rows (ideal / kinect / posegraph)."""
    cols = ["occlusion_iou", "candidate_precision", "candidate_recall", "visibility_f1", "loc_median_m", "loc_p90_m", "sr", "apl", "asppl"]
    head = ["map"] + ["occ IoU", "cand P", "cand R", "vis F1", "loc med (m)", "loc p90 (m)", "SR", "APL", "ASPPL"]
    lines = [f"### {preset}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, r in rows.items():
        lines.append("| " + " | ".join([name] + [_fmt(r.get(c)) for c in cols]) + " |")
    return "\n".join(lines)


def goals(results: dict) -> dict:
    """The issue's goals on the kinect rows, per preset: True when met (the SR goal at default
    settings, i.e. with the view check)."""
    out = {}
    for preset, rows in results.items():
        k, i = rows["kinect"], rows["ideal"]
        out[preset] = {
            "occlusion_iou>=0.8": k["occlusion_iou"] >= 0.8,
            "candidate_precision>=0.9": k["candidate_precision"] >= 0.9,
            "candidate_recall>=0.9": k["candidate_recall"] >= 0.9,
            "visibility_f1>=0.9": k["visibility_f1"] >= 0.9,
            "loc_median<=0.15": k["loc_median_m"] is not None and k["loc_median_m"] <= 0.15,
            "sr_within_0.05_of_ideal": abs(k["sr"] - i["sr"]) <= 0.05 + 1e-9,
            "sr_within_0.05_of_ideal_no_view_check": abs(rows["kinect, no view check"]["sr"] - rows["ideal, no view check"]["sr"]) <= 0.05 + 1e-9,
        }
    return out


def main() -> None:
    from pipelines.cli.make_scene import parse_resolution

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", default="easy,medium,hard")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=0, help="episodes per scene (0: every AVDB start)")
    ap.add_argument("--resolution", default="320x180", help="WxH of the rendered frames")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "bench_sensors")
    ap.add_argument("--workers", type=int, default=1, help="pomp-eval workers")
    args = ap.parse_args()
    size = parse_resolution(None, None, args.resolution)
    args.work.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    for preset in [p.strip() for p in args.presets.split(",") if p.strip()]:
        rows: dict[str, dict] = {}
        scenes = {}
        for sensor in ("ideal", "kinect"):
            scene, made_s = make_scene_once(args.work, preset, args.seed, size, sensor)
            scenes[sensor] = scene
            bundle = scene.parent / f"{scene.name}_rgbd"
            rows[sensor] = {"scene_s": round(made_s, 1), **build(scene, bundle, "rgbd"), **localisation_errors(scene, bundle)}
            rows[sensor].update(pomp_eval(bundle, scene.parent / f"{bundle.name}_eval", args.episodes, args.seed, args.workers))
            print(f"{preset} {sensor}: {json.dumps(rows[sensor])}", flush=True)
            off = pomp_eval(bundle, scene.parent / f"{bundle.name}_eval_noviewcheck", args.episodes, args.seed, args.workers, (NO_VIEW_CHECK,))
            rows[f"{sensor}, no view check"] = off
            print(f"{preset} {sensor}, no view check: {json.dumps(off)}", flush=True)
        bundle = scenes["kinect"].parent / f"{scenes['kinect'].name}_posegraph"
        rows["posegraph"] = {**build(scenes["kinect"], bundle, "posegraph"), **localisation_errors(scenes["kinect"], bundle)}
        rows["posegraph"].update(pomp_eval(bundle, bundle.parent / f"{bundle.name}_eval", args.episodes, args.seed, args.workers))
        print(f"{preset} posegraph (kinect scene): {json.dumps(rows['posegraph'])}", flush=True)
        results[preset] = rows
        print(table(preset, rows), flush=True)
    summary = {"seed": args.seed, "resolution": list(size), "episodes": args.episodes, "results": results, "goals": goals(results)}
    print(json.dumps(summary, sort_keys=True))


if __name__ == "__main__":
    main()
