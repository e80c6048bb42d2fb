"""`make bench`: every speed benchmark in one run, the headline ratios first.

    .venv/bin/python benchmarks/run_all.py [--hd] [--quick]

Runs benchmarks/planner.py, build_map.py (ideal and kinect sensors, 640x360; ``--hd`` adds the
1920x1080 run), eval.py and online.py one after another on this machine, each as its own process,
collects the JSON object each prints last, then prints the headline ratios (each measured side by
side within one benchmark run, so they compare across machines where absolute times do not) and
the full objects. ``--quick`` shrinks every benchmark (fewer episodes, the tiny preset) to check
that they all run. Without the real AVD metadata the evaluation benchmarks use a synthetic scene
and say so (`_bench_scene`).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def run(script: str, *args: str) -> dict:
    """The last JSON line `script` prints (its progress goes through to the terminal)."""
    t = time.perf_counter()
    lines = []
    with subprocess.Popen([sys.executable, str(HERE / script), *args], stdout=subprocess.PIPE, text=True) as proc:
        for line in proc.stdout:  # the benchmark's own report, as it comes
            if line.startswith("{"):
                lines.append(line)
            else:
                print(f"  {line}", end="", flush=True)
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"bench: {script} {' '.join(args)} failed (exit {proc.returncode})")
    out = json.loads(lines[-1])
    print(f"bench: {script} {' '.join(args)} done in {time.perf_counter() - t:.0f} s", file=sys.stderr, flush=True)
    return out


def headlines(res: dict) -> list[str]:
    """The ratios the project's speed goals are stated in."""
    p, e = res["planner"], res["eval"]
    lines = []
    for sensor in ("ideal", "kinect"):
        b = res[f"build_{sensor}"]
        lines.append(f"build / bare integration ({b['preset']} {b['image_size'][0]}x{b['image_size'][1]}, {sensor}): "
                     f"{b['build_over_bare_integration']:.2f}x (goal <= {1.3 if sensor == 'ideal' else 1.6}x)")  # fmt: skip
    lines.append(f"2 workers / 1 worker ({e['episodes']} episodes): {e['scaling']:.2f}x (goal >= 1.0x)")
    lines.append(f"a worker's first episode / its median: {e['first_over_median']:.2f}x (goal <= 1.5x)")
    if p.get("speedup_vs_pomdp_py"):
        lines.append(f"planner / pomdp-py POMCP (RockSample(7,8) simulations per second): {p['speedup_vs_pomdp_py']:.0f}x")
    else:
        lines.append("planner / pomdp-py: pomdp-py not installed (make bench installs the bench extra)")
    lines.append(f"belief update share of a planning step: particles {100 * p['belief_update_share']:.1f} %, "
                 f"exact {100 * p['belief_update_share_exact']:.1f} % (goal <= 5 %)")  # fmt: skip
    o = res["online"]
    lines.append(f"pomp-online / pomp planning step: {o['pomp-online']['ms_per_step_mean'] / o['pomp']['ms_per_step_mean']:.1f}x "
                 f"({o['pomp-online']['ms_per_step_mean']:.2f} ms vs {o['pomp']['ms_per_step_mean']:.2f} ms)")  # fmt: skip
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hd", action="store_true", help="add the 1920x1080 build (~20 min the first time)")
    ap.add_argument("--quick", action="store_true", help="small runs, to check that every benchmark works")
    args = ap.parse_args()
    small = ["--episodes", "10", "--avs-episodes", "3", "--pomdp-py-steps", "2"] if args.quick else []
    build = ["--preset", "tiny"] if args.quick else []
    episodes = ["--episodes", "4"] if args.quick else []
    res = {
        "planner": run("planner.py", *small),
        "build_ideal": run("build_map.py", *build, "--sensor", "ideal", *(["--hd"] if args.hd else [])),
        "build_kinect": run("build_map.py", *build, "--sensor", "kinect"),
        "eval": run("eval.py", *episodes),
        "online": run("online.py", *episodes),
    }
    print("\n== headline ratios (each measured side by side in one run)")
    for line in headlines(res):
        print(f"  {line}")
    print("\n== every figure")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
