"""Checked kernels (``POMP_CHECKED_KERNELS=1``, `planning.rawptr`): an out-of-bounds raw access
raises instead of touching memory, and planning gives the same results as unchecked.

The mode is read when `planning.rawptr` is first imported, so each run is a fresh interpreter.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]


def _run(function: str, checked: bool) -> dict:
    """`function` of this module, called in a fresh interpreter with the mode on or off; its JSON."""
    code = f"import json; from tests.planning.test_checked_kernels import {function}; print(json.dumps({function}()))"
    env = {**os.environ, "POMP_CHECKED_KERNELS": "1" if checked else "0"}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def out_of_bounds_accesses() -> dict:
    """Reads and writes one past either end of an array that sits inside a larger one, and a model bug."""
    from numba import njit
    from numba.core.errors import TypingError

    from planning.models.active_search import ActiveSearch
    from planning.models.base import env_step
    from planning.rawptr import CHECKED, address, i64p, store
    from planning.rng import make_rng

    @njit
    def read(h, i):
        return i64p(h)[i]

    @njit
    def write(h, i, v):
        store(i64p(h), i, v)

    def outcome(f, *args) -> str:
        try:
            return f"ok {f(*args)}"
        except IndexError as exc:
            return f"IndexError {exc}"

    outer = np.zeros(6, dtype=np.int64)
    inner = outer[1:5]  # its neighbours outer[0] and outer[5] are memory we may look at
    inner[:] = [10, 11, 12, 13]
    h = address(inner)
    result = {
        "checked": CHECKED,
        "read_last": outcome(read, h, 3),
        "read_past_end": outcome(read, h, 4),
        "read_before_start": outcome(read, h, -1),
        "write_past_end": outcome(write, h, 4, 7),
        "write_before_start": outcome(write, h, -1, 7),
        "outer_after": outer.tolist(),
    }
    if CHECKED:
        # an index bug in a real kernel: an action past the transition table's last row
        transitions = np.array([[1, 0], [1, 0]], dtype=np.int32)
        from mapping.visibility import VisibilityCache

        model = ActiveSearch(transitions, VisibilityCache.from_dense(np.array([5]), np.array([[False], [True]])))
        result["model_bug"] = outcome(env_step, model, model.state(1, 0), 2, make_rng(0))
        try:
            read(int(inner.ctypes.data), 0)
            result["bare_address"] = "accepted"
        except TypingError:
            result["bare_address"] = "refused"
    return result


def planning_workload() -> dict:
    """A few planning steps of the active-search planner with both beliefs, and a RockSample episode."""
    from planning.config import BeliefConfig, PlannerConfig, SearchConfig
    from planning.models.rocksample import RockSample
    from planning.planner import ActiveSearchPlanner
    from planning.rawptr import CHECKED
    from tests.planning.lattice_scenes import lattice_scene
    from planning.validation import simulate_episode

    scene = lattice_scene(nx=5, ny=4, margin_m=0.45, n_obstacles=1, max_range_m=2.0, seed=3)
    out = {"checked": CHECKED}
    for kind in ("particles", "exact"):
        cfg = PlannerConfig(search=SearchConfig(n_simulations=128), belief=BeliefConfig(kind=kind, n_particles=256))
        p = ActiveSearchPlanner(scene.pose_graph, scene.visibility, cfg, seed=1, start_pose=7)
        steps = []
        for _ in range(5):
            a, stats = p.plan()
            nxt = int(p.transitions[p.pose, a])
            u = p.update(a, nxt, 0)
            steps.append([a, repr(stats.value), stats.n_tree_nodes, u.n_kept, repr(u.belief_entropy)])
        out[kind] = steps
    rocksample = RockSample(rollout_policy="preferred")  # reads the most arrays per step
    e = simulate_episode(rocksample, SearchConfig(gamma=0.95, n_simulations=128), seed=2, n_particles=256, max_steps=12)
    out["rocksample"] = [list(e.actions), repr(e.discounted_return), e.simulations, e.recoveries]
    return out


def test_out_of_bounds_access_raises_in_checked_mode_and_corrupts_memory_otherwise():
    checked, unchecked = _run("out_of_bounds_accesses", True), _run("out_of_bounds_accesses", False)
    assert checked["checked"] and not unchecked["checked"]
    for r in (checked, unchecked):
        assert r["read_last"] == "ok 13"
    for key in ("read_past_end", "read_before_start", "write_past_end", "write_before_start"):
        assert checked[key].startswith("IndexError raw-pointer"), (key, checked[key])
    assert checked["outer_after"] == [0, 10, 11, 12, 13, 0]  # nothing outside the array was written
    assert checked["model_bug"].startswith("IndexError")
    assert checked["bare_address"] == "refused"  # no access escapes the check
    assert unchecked["outer_after"] == [7, 10, 11, 12, 13, 7]  # unchecked, the same writes land beside it


def test_planning_in_checked_mode_gives_the_unchecked_results():
    checked, unchecked = _run("planning_workload", True), _run("planning_workload", False)
    assert checked.pop("checked") and not unchecked.pop("checked")
    assert checked == unchecked
