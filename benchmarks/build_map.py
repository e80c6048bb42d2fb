"""Benchmark of pomp-build-map: stage times, and the whole build against Open3D's bare
VoxelBlockGrid integration of the same frames, run side by side on the same machine.

    .venv/bin/python benchmarks/build_map.py [--workdir out/bench_build_map] [--preset easy]
        [--width 640 --height 360] [--sensor ideal|kinect] [--hd [--hd-preset easy]]

Run 1: a synthetic scene of AVD size (preset ``easy``: 924 frames) at ``--width x --height``.
Run 2 (with ``--hd``): 1920x1080 frames like AVD, on preset ``--hd-preset`` (``easy``: the
same AVD-size scene; rendering it at 1080p takes ~20 min the first time, then the scene is reused
from the workdir; ``--hd-preset tiny`` gives a quick 192-frame run). "Bare integration" reads each frame's depth and colour
with ``o3d.t.io.read_image`` and integrates it with the build's voxel size, truncation, depth range
and block count, with the poses the build integrated (the refined ones), nothing else; both are
timed with Open3D already imported (~1.4 s here). The last line printed is one JSON object.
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


def bare_integration(scene_dir: Path, names: list[str], cfg, T_world_cam: dict[str, np.ndarray] | None = None) -> float:
    """Seconds to integrate the frames `names` with Open3D alone; `T_world_cam`: the poses the build
    integrated them with (refined ones), else the scene's."""
    import open3d as o3d
    import open3d.core as o3c

    from mapping.avd import load_scene
    from mapping.reconstruct import _block_count, frames_to_integrate

    scene = load_scene(scene_dir)
    idx = [scene.index[n] for n in names]
    colour = cfg.integrate_colour
    vbg = o3d.t.geometry.VoxelBlockGrid(
        ["tsdf", "weight"] + (["color"] if colour else []),
        [o3c.float32] * (3 if colour else 2),
        [[1], [1]] + ([[3]] if colour else []),
        cfg.voxel_size_m,
        cfg.block_resolution,
        _block_count(scene, frames_to_integrate(scene, cfg)[0], cfg),
        o3c.Device("CPU:0"),
    )
    K = o3c.Tensor(scene.intrinsics.K, o3c.float64)
    trunc = cfg.sdf_trunc_m / cfg.voxel_size_m
    t0 = time.perf_counter()
    for i in idx:
        im = scene.images[i]
        depth = o3d.t.io.read_image(str(scene.depth_path(im.name)))
        pose = im.T_world_cam if T_world_cam is None else T_world_cam[im.name]
        ext = o3c.Tensor(np.linalg.inv(pose), o3c.float64)
        try:
            coords = vbg.compute_unique_block_coordinates(depth, K, ext, 1000.0, cfg.depth_max_m, trunc)
        except RuntimeError as exc:  # a frame with no valid depth in range touches no block (the build skips it too)
            if "No block is touched" not in str(exc):
                raise
            continue
        if colour:
            rgb = o3d.t.io.read_image(str(scene.rgb_path(im.name)))  # uint8 with uint16 depth: supported
            vbg.integrate(coords, depth, rgb, K, K, ext, 1000.0, cfg.depth_max_m, trunc)
        else:
            vbg.integrate(coords, depth, K, ext, 1000.0, cfg.depth_max_m, trunc)
    vbg.extract_triangle_mesh(weight_threshold=cfg.weight_threshold)
    return time.perf_counter() - t0


def one_run(workdir: Path, preset: str, width: int, height: int, sensor: str = "ideal") -> dict:
    from mapping.build_config import BuildConfig
    from mapping.synthetic import make_scene
    from pipelines.mapbuild.orchestrator import build_map

    tag = f"{preset}_{width}x{height}" + ("" if sensor == "ideal" else f"_{sensor}")
    scene_dir = workdir / tag
    if not (scene_dir / "annotations.json").is_file():
        t = time.perf_counter()
        made = make_scene(scene_dir, preset, seed=0, width=width, height=height, force=True, sensor=sensor)
        print(made.line(), f"(rendered in {time.perf_counter() - t:.0f} s)", flush=True)
    cfg = BuildConfig()
    import open3d  # noqa: F401  imported before either clock starts: the bare integration, run second, never pays it

    t = time.perf_counter()
    report = build_map(scene_dir, workdir / f"bundle_{tag}", cfg, force=True, rrd=True)
    build_s = time.perf_counter() - t
    m = report.bundle.manifest
    names = list(m["stages"]["reconstruct"]["info"].get("frames_integrated_names", [])) or _integrated(scene_dir, cfg)
    graph = report.bundle.pose_graph
    used = {n: report.bundle.camera_poses[graph.index_of(n)] for n in names}  # the build's (refined) poses
    bare_s = bare_integration(scene_dir, names, cfg.reconstruct, used)
    stage_s = {s.name: round(s.seconds, 3) for s in report.stages}
    vinfo = m["stages"]["visibility"]["info"]
    out = {
        "preset": preset,
        "sensor": sensor,
        "image_size": [width, height],
        "frames": report.bundle.pose_graph.n_poses,
        "frames_integrated": m["stages"]["reconstruct"]["info"]["frames_integrated"],
        "stage_seconds": stage_s,
        "build_seconds": round(build_s, 3),
        "bare_integration_seconds": round(bare_s, 3),
        "build_over_bare_integration": round(build_s / bare_s, 3),
        "visibility_seconds_per_1000_poses": vinfo["seconds_per_1000_poses"],
        "quality": {k: m["quality"][k] for k in ("occlusion_iou", "candidate_precision", "candidate_recall", "visibility_f1")},
    }
    print(report.table(), flush=True)
    print(f"{preset} {width}x{height}: build {build_s:.1f} s, bare integration {bare_s:.1f} s, ratio {build_s / bare_s:.2f}", flush=True)
    return out


def _integrated(scene_dir: Path, cfg) -> list[str]:
    from mapping.avd import load_scene
    from mapping.reconstruct import frames_to_integrate

    scene = load_scene(scene_dir)
    idx, _ = frames_to_integrate(scene, cfg.reconstruct)
    return [scene.images[i].name for i in idx if scene.depth_path(scene.images[i].name).is_file()]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=ROOT / "out" / "bench_build_map")
    ap.add_argument("--preset", default="easy")
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=360)
    ap.add_argument("--sensor", choices=("ideal", "kinect"), default="ideal", help="the synthetic scene's depth sensor (kinect: Kinect v2 artefacts, COLMAP-like pose errors)")
    ap.add_argument("--hd", action="store_true", help="also a 1920x1080 run (rendering it takes ~20 min the first time)")
    ap.add_argument("--hd-preset", default="easy")
    ap.add_argument("--no-hd", action="store_true", help="(the default; kept for old command lines)")
    args = ap.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    runs = [one_run(args.workdir, args.preset, args.width, args.height, args.sensor)]
    if args.hd and not args.no_hd:
        runs.append(one_run(args.workdir, args.hd_preset, 1920, 1080, args.sensor))
    main_run = runs[0]
    print(json.dumps({**main_run, "runs": runs}))


if __name__ == "__main__":
    main()
