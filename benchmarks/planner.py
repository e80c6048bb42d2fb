"""Benchmark of the planning package: POMCP speed and returns, against pomdp-py, and the
active-search planner's time per step.

    .venv/bin/python benchmarks/planner.py [--episodes 100] [--avs-episodes 20] [--pomdp-py-steps 10]

Measured in one run, on one core (nothing here is multi-threaded):

1. RockSample(7,8) (POMCP paper's definition, the standard layout), 1024 simulations per move,
   discount 0.95, horizon gamma^d < 0.01 (90 steps), c = 20, 1024 particles: `--episodes`
   episodes with uniform-legal rollouts (the rollout pomdp-py's RockSample uses), then with POMCP's
   preferred-action rollouts. Simulations per second = simulations / time inside the searches.
2. pomdp-py's POMCP (Cython) on its own RockSample with the same layout, start, sensor, discount,
   depth (90), c (20) and 1024 simulations: `--pomdp-py-steps` real steps of one episode. Needs
   the optional extra ``bench`` (``pip install pomdp-py``); without it this part says so and the
   rest still runs. Differences of pomdp-py's model: moves into a wall clamp instead of being
   illegal, Sample and Check are always allowed (a sampled rock turns bad), y points south.
3. Active search: a synthetic geometric scene (`tests.planning.lattice_scenes.lattice_scene`: a lattice of
   positions x 12 headings, line of sight through box obstacles) with >= 1500 poses and >= 3000
   candidate cells; `--avs-episodes` searches for random targets from random starts with the
   default planner (1024 simulations, 1024 particles, gamma 0.97), each up to 60 moves:
   planning time per step and the belief update's share of a step (update / (plan + update)),
   for the particle belief (headline) and the exact one.

The JIT compilation is done before any timing (a short warm-up per model). The last line printed
is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from planning.config import BeliefConfig, PlannerConfig, SearchConfig  # noqa: E402
from planning.models.rocksample import ROCKS_7_8, START_7_8, RockSample  # noqa: E402
from planning.planner import ActiveSearchPlanner  # noqa: E402
from tests.planning.lattice_scenes import lattice_scene  # noqa: E402
from planning.validation import mean_return, simulate_episode  # noqa: E402

RS_SEARCH = SearchConfig(gamma=0.95, epsilon=0.01, n_simulations=1024)


def rocksample(policy: str, episodes: int) -> dict:
    model = RockSample(rollout_policy=policy)
    simulate_episode(model, SearchConfig(gamma=0.95, n_simulations=64), seed=10_000)  # JIT warm-up
    t0 = time.perf_counter()
    mean, se, results = mean_return(model, RS_SEARCH, episodes, seed=0)
    wall = time.perf_counter() - t0
    sims = sum(r.simulations for r in results)
    secs = sum(r.search_seconds for r in results)
    rates = [r.simulations / r.search_seconds for r in results]
    out = {
        "policy": policy,
        "episodes": episodes,
        "return_mean": mean,
        "return_se": se,
        "steps_mean": float(np.mean([r.steps for r in results])),
        "sims_per_s": sims / secs,
        "sims_per_s_best_episode": float(max(rates)),
        "wall_s": wall,
    }
    print(
        f"RockSample(7,8) {policy:9s} rollouts: return {mean:6.2f} ± {se:.2f} over {episodes} episodes "
        f"({out['steps_mean']:.1f} steps), {out['sims_per_s']:,.0f} sims/s in searches "
        f"(best episode {out['sims_per_s_best_episode']:,.0f}), {wall:.1f} s wall"
    )
    return out


def pomdp_py_rocksample(steps: int) -> dict | None:
    try:
        import pomdp_py
        from pomdp_py.problems.rocksample import rocksample_problem as rsp
    except ImportError as exc:
        print(f"pomdp-py: NOT INSTALLED ({exc}); install the optional extra: .venv/bin/pip install pomdp-py")
        return None
    import contextlib
    import io
    import random
    from importlib.metadata import version as dist_version

    random.seed(0)
    rock_locs = {xy: i for i, xy in enumerate(ROCKS_7_8)}
    init_state = rsp.State(START_7_8, tuple(rsp.RockType.random() for _ in ROCKS_7_8), False)
    belief = rsp.init_particles_belief(len(ROCKS_7_8), 1024, init_state, belief="uniform")
    problem = rsp.RockSampleProblem(7, len(ROCKS_7_8), init_state, rock_locs, belief, half_efficiency_dist=20)
    planner = pomdp_py.POMCP(
        max_depth=90, discount_factor=0.95, num_sims=1024, exploration_const=20,
        rollout_policy=problem.agent.policy_model, num_visits_init=0,
    )  # fmt: skip
    n_sims, secs = 0, 0.0
    for _ in range(steps):
        action = planner.plan(problem.agent)
        n_sims += planner.last_num_sims
        secs += planner.last_planning_time
        problem.env.state_transition(action, execute=True)
        obs = problem.env.provide_observation(problem.agent.observation_model, action)
        problem.agent.update_history(action, obs)
        with contextlib.redirect_stdout(io.StringIO()):  # its particle reinvigoration prints a line per step
            planner.update(problem.agent, action, obs)
        if problem.env.state.terminal:
            break
    rate = n_sims / secs
    version = dist_version("pomdp-py")
    print(f"pomdp-py {version} POMCP on RockSample(7,8): {n_sims} sims in {secs:.2f} s = {rate:,.0f} sims/s")
    return {"sims_per_s": rate, "simulations": n_sims, "seconds": secs, "version": version}


def active_search(episodes: int, kind: str, scene, max_steps: int = 60) -> dict:
    vis, graph = scene.visibility, scene.pose_graph
    cfg = PlannerConfig(belief=BeliefConfig(kind=kind))
    warm = ActiveSearchPlanner(graph, vis, PlannerConfig(search=SearchConfig(n_simulations=32), belief=BeliefConfig(kind=kind)))
    a, _ = warm.plan()
    warm.update(a, int(warm.transitions[0, a]), 0)  # JIT warm-up
    csc_ptr, csc_idx = vis.poses_seeing()
    rng = np.random.default_rng(0)
    plan_s, update_s, found, steps = [], [], 0, []
    for ep in range(episodes):
        target = int(rng.integers(vis.n_candidates))
        seers = set(csc_idx[csc_ptr[target] : csc_ptr[target + 1]].tolist())
        start = int(rng.integers(graph.n_poses))
        planner = ActiveSearchPlanner(graph, vis, cfg, seed=ep, start_pose=start)
        for step in range(max_steps):
            a, stats = planner.plan()
            plan_s.append(stats.seconds)
            nxt = int(planner.transitions[planner.pose, a])
            obs = int(nxt in seers)
            update_s.append(planner.update(a, nxt, obs).seconds)
            if obs:
                found += 1
                break
        steps.append(step + 1)
    plan_ms, upd_ms = 1e3 * np.array(plan_s), 1e3 * np.array(update_s)
    out = {
        "belief": kind,
        "episodes": episodes,
        "steps": len(plan_s),
        "found": found,
        "plan_ms_mean": float(plan_ms.mean()),
        "plan_ms_median": float(np.median(plan_ms)),
        "plan_ms_p90": float(np.percentile(plan_ms, 90)),
        "update_ms_mean": float(upd_ms.mean()),
        "belief_update_share": float(upd_ms.sum() / (plan_ms.sum() + upd_ms.sum())),
    }
    print(
        f"active search ({kind:9s}): {out['steps']} steps, found {found}/{episodes} within {max_steps} moves; "
        f"plan {out['plan_ms_mean']:.2f} ms/step mean, {out['plan_ms_median']:.2f} median, {out['plan_ms_p90']:.2f} p90; "
        f"update {out['update_ms_mean']:.3f} ms = {100 * out['belief_update_share']:.1f} % of a step"
    )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=100, help="RockSample episodes per rollout policy")
    ap.add_argument("--avs-episodes", type=int, default=20, help="active-search episodes per belief kind")
    ap.add_argument("--pomdp-py-steps", type=int, default=10, help="real steps planned with pomdp-py")
    args = ap.parse_args()
    print(f"python {platform.python_version()}, {platform.machine()}; single-threaded")

    legal = rocksample("legal", args.episodes)
    preferred = rocksample("preferred", args.episodes)
    ours_again = rocksample("legal", max(5, args.episodes // 10))  # beside pomdp-py, same load
    theirs = pomdp_py_rocksample(args.pomdp_py_steps)
    speedup = None
    if theirs is not None:
        speedup = ours_again["sims_per_s"] / theirs["sims_per_s"]
        print(f"speed-up over pomdp-py: {speedup:.0f}x (ours {ours_again['sims_per_s']:,.0f} sims/s measured just before)")

    t0 = time.perf_counter()
    scene = lattice_scene(nx=14, ny=11, seed=0)
    g, v = scene.pose_graph, scene.visibility
    print(
        f"synthetic AVS scene: {g.n_poses} poses ({len(set(g.position_id.tolist()))} positions x 12), "
        f"{v.n_candidates} candidate cells, {v.indices.size / g.n_poses:.0f} seen per pose, built in {time.perf_counter() - t0:.1f} s"
    )
    avs = active_search(args.avs_episodes, "particles", scene)
    avs_exact = active_search(args.avs_episodes, "exact", scene)

    result = {
        "rocksample78_sims_per_s": legal["sims_per_s"],
        "rocksample78_return_1024": legal["return_mean"],
        "rocksample78_return_1024_se": legal["return_se"],
        "rocksample78_rollout": "legal",
        "rocksample78_preferred_sims_per_s": preferred["sims_per_s"],
        "rocksample78_preferred_return_1024": preferred["return_mean"],
        "rocksample78_preferred_return_1024_se": preferred["return_se"],
        "rocksample78_episodes": args.episodes,
        "pomdp_py_sims_per_s": None if theirs is None else theirs["sims_per_s"],
        "pomdp_py_installed": theirs is not None,
        "speedup_vs_pomdp_py": speedup,
        "avs_ms_per_step": avs["plan_ms_mean"],
        "avs_ms_per_step_median": avs["plan_ms_median"],
        "avs_exact_ms_per_step": avs_exact["plan_ms_mean"],
        "belief_update_share": avs["belief_update_share"],
        "belief_update_share_exact": avs_exact["belief_update_share"],
        "avs_poses": g.n_poses,
        "avs_candidates": v.n_candidates,
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
