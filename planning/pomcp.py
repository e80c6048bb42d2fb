"""POMCP (Silver & Veness, "Monte-Carlo Planning in Large POMDPs", NeurIPS 2010), compiled.

The search tree alternates history nodes ("vnodes": N(h)) and action nodes ("qnodes": N(ha),
V(ha)); an action node's children are the history nodes hao, one per observation o. Each
simulation draws a state from the root belief, descends the tree choosing

    a = argmax_b  V(hb) + c * sqrt(ln N(h) / N(hb))          (UCB1; N(hb) = 0 first, ties at random)

steps the generative model, adds the first history not yet in the tree, runs the rollout policy
from it until a terminal state or depth d with gamma^d < epsilon, and backs the discounted return
up the path: N(h) += 1, N(ha) += 1, V(ha) += (R - V(ha)) / N(ha). The real action is the
greedy argmax_a V(ha) at the root.

The tree's storage (a struct of arrays, its growth and re-rooting after the real step) is
`planning.tree`; the beliefs the root states come from are `planning.belief`.

Every draw comes from the explicit generator (`planning.rng`), so the same seed gives the same
search. All loops run in numba; Python only sizes arrays and, for a time budget, runs the
simulations in batches and reads the clock between them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from planning.config import SearchConfig
from planning.models.base import Model
from planning.rng import randint, state_address, uniform
from planning.tree import N_VNODES, ROOT, UNEXPANDED, SearchTree, child_slot, expand, is_absent, is_illegal

#: simulations per compiled call when searching to a time budget (the clock is read between calls)
TIME_BATCH = 32


@dataclass(frozen=True)
class SearchResult:
    """What one search found.

    Attributes:
        action: the greedy root action (index into the model's actions).
        value: V(h, action) at the root, the estimated discounted return (reward units).
        simulations: simulations run in this search.
        seconds: wall-clock time of the search, seconds.
        n_tree_nodes: history nodes in the tree after the search (reused ones included), count.
        action_values: float64 (A,) V(h, a) at the root; nan for unvisited or illegal actions.
        action_visits: int64 (A,) N(h, a) at the root; -1 for illegal actions.
    """

    action: int
    value: float
    simulations: int
    seconds: float
    n_tree_nodes: int
    action_values: np.ndarray
    action_visits: np.ndarray


def horizon(gamma: float, epsilon: float, max_depth: int | None = None) -> int:
    """The depth d at which a simulation stops: the least d with gamma^d < epsilon, capped by max_depth."""
    if gamma >= 1.0:
        d = max_depth if max_depth is not None else 1000
    else:
        d = max(1, math.ceil(math.log(epsilon) / math.log(gamma)))
        if gamma**d >= epsilon:  # float rounding at the boundary
            d += 1
    return min(d, max_depth) if max_depth is not None else d


class POMCP:
    """A POMCP search over one compiled model (see `planning.models.base` for the protocol).

    The belief is not kept here: each `search` takes the root states to sample from (unweighted
    particles, or a categorical when `root_weights` is given); `planning.belief` maintains them.
    """

    def __init__(self, model: Model, config: SearchConfig, rng: np.ndarray):
        self.model = model
        self.params = model.params
        self.config = config
        self.rng = rng
        self._rng = state_address(rng)
        c = config.exploration_constant
        self.c = float(c if c is not None else model.reward_range)
        self.max_depth = horizon(config.gamma, config.epsilon, config.max_depth)
        self.n_actions = int(model.n_actions)
        self.n_obs = int(model.n_obs)
        self._path_v = np.zeros(self.max_depth + 1, dtype=np.int64)
        self._path_q = np.zeros(self.max_depth + 1, dtype=np.int64)
        self._path_r = np.zeros(self.max_depth + 1, dtype=np.float64)
        self.tree = SearchTree(self.n_actions, self.n_obs)

    def reset(self) -> None:
        """Forget the tree (the next search starts from an empty one)."""
        self.tree.reset()

    @property
    def n_tree_nodes(self) -> int:
        return self.tree.n_vnodes

    def search(self, root_states: np.ndarray, root_weights: np.ndarray | None = None) -> SearchResult:
        """Run the configured budget of simulations from the root and return the greedy action.

        Args:
            root_states: int64 (M,) states to draw the root state from, uniformly (particles).
            root_weights: optional float64 (M,) non-negative weights (a categorical belief).
        """
        t0 = time.perf_counter()
        root_states = np.ascontiguousarray(root_states, dtype=np.int64)
        if root_states.shape[0] == 0:
            raise ValueError("POMCP.search needs at least one root state")
        if root_weights is None:
            cdf = np.zeros(0, dtype=np.float64)
        else:
            cdf = np.cumsum(np.asarray(root_weights, dtype=np.float64))
            if not cdf[-1] > 0:
                raise ValueError("root_weights sum to zero")
        tree = self.tree
        tree.reserve(1)
        if not tree.root_expanded:
            s0 = root_states[_draw_root(root_states, cdf, self._rng)]
            expand(self.params, ROOT, s0, tree.v_first_q, tree.q_count, tree.q_value, tree.q_child, tree.sizes)
        cfg = self.config
        n_done = 0
        if cfg.time_budget_s is None:
            tree.reserve(cfg.n_simulations)
            self._run(root_states, cdf, cfg.n_simulations)
            n_done = cfg.n_simulations
        else:
            deadline = t0 + cfg.time_budget_s
            while True:
                tree.reserve(TIME_BATCH)
                self._run(root_states, cdf, TIME_BATCH)
                n_done += TIME_BATCH
                if time.perf_counter() >= deadline:
                    break
        a = int(_greedy(tree.v_first_q, tree.q_count, tree.q_value, self.n_actions, self._rng))
        first = int(tree.v_first_q[ROOT])
        counts = tree.q_count[first : first + self.n_actions].copy()
        values = np.where(counts > 0, tree.q_value[first : first + self.n_actions], np.nan)
        return SearchResult(
            action=a,
            value=float(tree.q_value[first + a]),
            simulations=n_done,
            seconds=time.perf_counter() - t0,
            n_tree_nodes=self.n_tree_nodes,
            action_values=values,
            action_visits=counts,
        )

    def _run(self, root_states: np.ndarray, cdf: np.ndarray, n: int) -> None:
        _simulate(
            self.params, root_states, cdf, n, *self.tree.arrays(),
            self._path_v, self._path_q, self._path_r,
            self.config.gamma, self.c, self.max_depth, self._rng,
        )  # fmt: skip

    def advance(self, action: int, observation: int) -> bool:
        """After the real (action, observation): keep the subtree below it (if configured and present).

        Returns True when a subtree was reused; otherwise the tree is reset.
        """
        cfg = self.config
        room = cfg.n_simulations if cfg.time_budget_s is None else TIME_BATCH  # what the next search reserves first
        if cfg.reuse_tree and self.tree.reroot(action, observation, room):
            return True
        self.reset()
        return False


# -- compiled kernels ---------------------------------------------------------------------------


@njit(cache=True)
def _draw_root(root_states, cdf, rng):
    if cdf.shape[0] == 0:
        return randint(rng, root_states.shape[0])
    i = np.searchsorted(cdf, uniform(rng) * cdf[-1], side="right")
    return min(i, cdf.shape[0] - 1)


@njit(cache=True, inline="always")
def _ucb(v, v_count, v_first_q, q_count, q_value, n_actions, c, rng):
    first = v_first_q[v]
    c_root_log_n = c * np.sqrt(np.log(v_count[v])) if v_count[v] > 0 else 0.0
    best = -np.inf
    best_a = -1
    n_best = 0
    for a in range(n_actions):
        n = q_count[first + a]
        if is_illegal(n):
            continue
        score = np.inf if n == 0 else q_value[first + a] + c_root_log_n / np.sqrt(n)
        if score > best:
            best = score
            best_a = a
            n_best = 1
        elif score == best:
            n_best += 1
            if randint(rng, n_best) == 0:
                best_a = a
    return best_a


@njit(cache=True)
def _greedy(v_first_q, q_count, q_value, n_actions, rng):
    """argmax_a V(root, a) over visited actions, ties at random; a random legal one if none is visited."""
    first = v_first_q[ROOT]
    best = -np.inf
    best_a = -1
    n_best = 0
    for a in range(n_actions):
        if q_count[first + a] <= 0:  # unvisited or ILLEGAL
            continue
        val = q_value[first + a]
        if val > best:
            best = val
            best_a = a
            n_best = 1
        elif val == best:
            n_best += 1
            if randint(rng, n_best) == 0:
                best_a = a
    if best_a >= 0:
        return best_a
    n_legal = 0
    for a in range(n_actions):
        if not is_illegal(q_count[first + a]):
            n_legal += 1
            if randint(rng, n_legal) == 0:
                best_a = a
    return best_a


@njit(cache=True, inline="always")
def _rollout(model, s, depth, max_depth, gamma, rng):
    total = 0.0
    disc = 1.0
    while depth < max_depth:
        a = model.rollout_action(s, rng)
        s, o, r, term = model.step(s, a, rng)
        total += disc * r
        if term:
            break
        disc *= gamma
        depth += 1
    return total


@njit(cache=True)
def _simulate(model, root_states, cdf, n_sims, v_count, v_first_q, v_size, q_count, q_value, q_child, sizes,
              path_v, path_q, path_r, gamma, c, max_depth, rng):  # fmt: skip
    n_actions = model.n_actions
    n_obs = model.n_obs
    for _ in range(n_sims):
        s = root_states[_draw_root(root_states, cdf, rng)]
        model.begin_simulation()
        v = ROOT
        depth = 0
        n_path = 0
        tail = 0.0
        grew = 0  # 1 once this simulation added a history node (its ancestors' v_size grow by one)
        while True:
            if is_absent(v_first_q[v]):
                # A history new to the tree: add its action nodes, estimate it by a rollout.
                expand(model, v, s, v_first_q, q_count, q_value, q_child, sizes)
                tail = _rollout(model, s, depth, max_depth, gamma, rng)
                break
            a = _ucb(v, v_count, v_first_q, q_count, q_value, n_actions, c, rng)
            q = v_first_q[v] + a
            s, o, r, term = model.step(s, a, rng)
            path_v[n_path] = v
            path_q[n_path] = q
            path_r[n_path] = r
            n_path += 1
            depth += 1
            if term or depth >= max_depth:
                break
            slot = child_slot(q, n_obs, o)
            child = q_child[slot]
            if is_absent(child):
                child = sizes[N_VNODES]
                sizes[N_VNODES] += 1
                v_count[child] = 0
                v_first_q[child] = UNEXPANDED
                v_size[child] = 1
                q_child[slot] = child
                grew = 1
            v = child
        g = tail
        for k in range(n_path - 1, -1, -1):
            g = path_r[k] + gamma * g
            v_count[path_v[k]] += 1
            v_size[path_v[k]] += grew
            q = path_q[k]
            q_count[q] += 1
            q_value[q] += (g - q_value[q]) / q_count[q]
