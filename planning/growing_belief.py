"""Search in an unknown environment: the belief over a growing state space and the per-step
planner on the known part of the world (the POMP++ setting; Giuliari et al., IROS 2021).

**Hypothesis space.** Every grid cell not known to be EMPTY or OCCLUSION: known CANDIDATE cells and
all UNKNOWN cells (the target may be in unexplored space). `GrowingBelief` holds an exact
categorical belief over the flat grid cells, uniform over the grid at the start.

**Update rule (the growing state space).** After a move to pose p with observation o, with S the
cells p sees (in range, before the first occluder) and R the cells just revealed:

    b'(c) ∝ b(c) · [c not revealed EMPTY/OCCLUSION] · P(o | c ∈ S)

with the detector model's P(1 | seen) = 1 - miss, P(1 | unseen) = false positive. Dropping a cell
revealed EMPTY/OCCLUSION and renormalising moves its mass onto all remaining cells in proportion to
their mass — the exact posterior under "the target is not in a free or occupied cell". Newly
revealed CANDIDATE cells keep the mass they had as UNKNOWN cells. This plays the role of POMP++'s
belief reinvigoration onto newly revealed cells: the planner's particles are redrawn every step from
this posterior, so new cells get particles in proportion to their mass. If an observation
contradicts the whole belief (possible only with a deterministic detector model), the belief
restarts uniform over the hypothesis cells not yet seen. And once the cells the known poses can see
hold so little mass that finding the target there no longer pays for the walk (the expected reward,
``found_reward`` times that mass, below `REVIVE_REVISITS` revisits: 0.05 of the mass at the paper's
+1000 / -10), the belief restarts uniform over the hypothesis cells they see
(`GrowingBelief.revive`): a detection was missed there (AVD's boxes are annotations, not the 2-D
line of sight), and without this the planner has no value anywhere and wanders. Measured (gt
detector, AVDB, seed 0, 40 episodes; 30 on tiny), SR without the revive (and without docking's
destination tries) / with both, the revive at 1e-6 of the mass / at this threshold: tiny 0.77 / 0.80 / 0.83, medium 0.85 / 0.85 / 0.82, easy 0.95 and hard
0.95 throughout; one episode's luck either way on medium, the wandering gone on tiny.

**Planner.** `plan_known` builds an `ActiveSearchPlanner` each step on the known poses (stood on,
or one known move away; the moves out of an unvisited pose are unknown, so blocked) and columns =
the hypothesis cells some known pose is predicted to see, plus one "elsewhere" column holding the
rest of the mass (never seen from a known pose). Unknown cells carry prior mass and are predicted
visible, so poses facing unexplored space have value: the agent is drawn to frontiers. Every view of
a spot the agent knows a pose of is known, with its rotations (`mapping.online_map`): a forward
move onto a new spot opens all its headings to the simulations instead of dead-ending there.

**The tree is rebuilt every step (the rule, and why not POMP++'s "kept where still valid").** A
kept subtree is valid only if the map did not change after the real step: its nodes' values were
estimated on the previous known subgraph (poses whose moves were unknown are dead ends in it) and
previous columns (each column's mass and which poses see it). After a new frame the known poses,
their moves and the predicted views change, and the planner's pose and column indices change with
them. Measured with `pomp-online` (gt detector): the map changed after 84 % of the search steps on
Home_003_2 (179 of 212, 6 EAT episodes) and 98 % on the hard preset (50 of 51, 6 AVDB episodes),
so a tree kept only where still valid would serve at most one step in six there (one in fifty on
the hard preset); re-indexing and re-weighting a stale tree was not tried. Not kept, for that
small gain, in a step already within the time goal; the belief is carried over exactly instead.
`benchmarks/online.py` measures the per-step cost.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from mapping.posegraph import BLOCKED, PoseGraph
from mapping.visibility import VisibilityCache
from planning.belief import entropy
from planning.config import PlannerConfig
from planning.planner import ActiveSearchPlanner


#: `GrowingBelief.revive`'s threshold in revisits: the visible mass must promise at least this many revisits' worth of reward.
REVIVE_REVISITS = 5.0


def revive_mass(config: PlannerConfig) -> float:
    """The visible mass below which the belief restarts (the module's rule), unitless in (0, 1)."""
    r = config.rewards
    return min(1.0, REVIVE_REVISITS * abs(r.revisit_reward) / r.found_reward) if r.found_reward > 0 else 1.0


class GrowingBelief:
    """Exact belief over flat grid cells for the unknown-map search (the module's rule)."""

    def __init__(self, n_cells: int, miss_probability: float = 0.0, false_positive_probability: float = 0.0) -> None:
        self.probs = np.full(n_cells, 1.0 / n_cells)
        self.miss = float(miss_probability)
        self.false_positive = float(false_positive_probability)
        self.recovered = False

    def update(self, hypothesis: np.ndarray, seen: np.ndarray, observation: int) -> bool:
        """Condition on the map (`hypothesis`: bool (n_cells,) cells still possible) and the frame
        (`seen`: int64 flat cells seen, `observation` 0/1). True if the belief had to restart."""
        p = self.probs * hypothesis
        w = np.full(p.shape[0], self.false_positive if observation else 1.0 - self.false_positive)
        w[seen] = (1.0 - self.miss) if observation else self.miss
        post = p * w
        total = post.sum()
        if total > 0:
            self.probs = post / total
            return False
        self.recovered = True
        fresh = hypothesis.astype(np.float64)
        fresh[seen] = 0.0
        if fresh.sum() == 0:
            fresh = hypothesis.astype(np.float64)
        self.probs = fresh / fresh.sum()
        return True

    def revive(self, visible: np.ndarray, hypothesis: np.ndarray, min_mass: float) -> bool:
        """If the cells `visible` (bool (n_cells,): those known poses are predicted to see) hold
        less than `min_mass` of the belief, restart it uniform over the hypothesis cells among them
        (the module's rule); True if it did."""
        cells = visible & hypothesis
        if not cells.any() or float(self.probs[cells].sum()) >= min_mass:
            return False
        self.recovered = True
        self.probs = cells / float(cells.sum())
        return True

    def entropy(self) -> float:
        return entropy(self.probs)


@njit(cache=True)
def _columns(flat, lengths, probs):  # pragma: no cover - compiled
    """The planner's columns from the known poses' views (`flat`: the views one after another,
    `lengths`: each view's length): int64 ascending cells some view holds that have mass, and the
    CSR (int64 indptr, int32 indices) of each view's columns, in view order. Compiled: a sort and a
    search over every view's cells cost ~3 ms a step at a thousand known poses."""
    n = probs.size
    in_view = np.zeros(n, dtype=np.bool_)
    for c in flat:
        in_view[c] = True
    column = np.full(n, -1, dtype=np.int64)
    cells = np.empty(n, dtype=np.int64)
    k = 0
    for c in range(n):
        if in_view[c] and probs[c] > 0:
            column[c] = k
            cells[k] = c
            k += 1
    indptr = np.zeros(lengths.size + 1, dtype=np.int64)
    indices = np.empty(flat.size, dtype=np.int32)
    m = 0
    i = 0
    for r in range(lengths.size):
        for _ in range(lengths[r]):
            j = column[flat[i]]
            i += 1
            if j >= 0:
                indices[m] = j
                m += 1
        indptr[r + 1] = m
    return cells[:k].copy(), indptr, indices[:m].copy()


@dataclass(frozen=True)
class OnlinePlanStats:
    """One planning step on the known map.

    Attributes:
        action: action index (into the config's actions).
        value: the planner's value of it, reward units.
        simulations: POMCP simulations run.
        seconds: wall time of the whole step (predicted views, planner build, search), seconds.
        n_poses, n_columns: size of the planning problem (known poses, columns incl. "elsewhere").
    """

    action: int
    value: float
    simulations: int
    seconds: float
    n_poses: int
    n_columns: int


def plan_known(
    graph: PoseGraph,
    known: np.ndarray,
    visited: np.ndarray,
    views: dict[int, np.ndarray],
    probs: np.ndarray,
    pose: int,
    config: PlannerConfig,
    seed: int,
) -> OnlinePlanStats:
    """One POMCP step on the known subgraph (the module's planner).

    Args:
        graph: the world's pose graph (`mapping.online_map.OnlineMap.known_graph`: unvisited poses' moves BLOCKED).
        known, visited: bool (N,) known and stood-on poses.
        views: known pose → int64 flat cells it is predicted to see.
        probs: float64 (n_cells,) the belief over flat cells.
        pose: the agent's pose (known, visited).
        config: planner configuration; `seed`: this step's seed.
    """
    t0 = time.perf_counter()
    poses = np.flatnonzero(known)
    local = np.full(graph.n_poses, -1, dtype=np.int64)
    local[poses] = np.arange(poses.size)
    rows = [views[p] for p in poses.tolist()]
    lengths = np.array([r.size for r in rows], dtype=np.int64)
    flat = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    cells, indptr, indices = _columns(flat, lengths, probs)
    elsewhere = max(0.0, 1.0 - float(probs[cells].sum()))
    prior = np.append(probs[cells], elsewhere)
    vis = VisibilityCache(np.arange(cells.size + 1, dtype=np.int64), indptr, indices)
    nxt = graph.next_pose[poses]
    nxt = np.where(nxt == BLOCKED, BLOCKED, local[np.maximum(nxt, 0)]).astype(np.int32)
    sub = PoseGraph(tuple(graph.image_names[p] for p in poses), graph.position_xy_m[poses], graph.camera_z_m[poses],
                    graph.heading_rad[poses], nxt, graph.position_id[poses])  # fmt: skip
    planner = ActiveSearchPlanner(sub, vis, config, seed=seed, start_pose=int(local[pose]), prior=prior)
    for p in np.flatnonzero(visited):
        planner.model.visit(int(local[p]))
    action, stats = planner.plan()
    return OnlinePlanStats(int(action), float(stats.value), int(stats.simulations), time.perf_counter() - t0, int(poses.size), int(cells.size + 1))
