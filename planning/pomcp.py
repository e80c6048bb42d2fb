"""POMCP (Silver & Veness, "Monte-Carlo Planning in Large POMDPs", NeurIPS 2010), compiled.

The search tree alternates history nodes ("vnodes": N(h)) and action nodes ("qnodes": N(ha),
V(ha)); an action node's children are the history nodes hao, one per observation o. Each
simulation draws a state from the root belief, descends the tree choosing

    a = argmax_b  V(hb) + c * sqrt(ln N(h) / N(hb))          (UCB1; N(hb) = 0 first, ties at random)

steps the generative model, adds the first history not yet in the tree, runs the rollout policy
from it until a terminal state or depth d with gamma^d < epsilon, and backs the discounted return
up the path: N(h) += 1, N(ha) += 1, V(ha) += (R - V(ha)) / N(ha). The real action is the
greedy argmax_a V(ha) at the root.

Storage is a struct of arrays sized ahead of each batch of simulations (one batch adds at most
one history node and one expansion per simulation), so the compiled loop never allocates:
vnode v: ``v_count[v]``, ``v_first_q[v]`` (its action nodes are ``v_first_q[v] + a``, -1 while
not expanded); qnode q: ``q_count[q]`` (-1 marks an illegal action), ``q_value[q]``,
``q_child[q * n_obs + o]`` (-1 if absent). The root is always vnode 0; reusing the subtree after
the real (a, o) copies it into fresh arrays with hao as the new root.

Observations are small integers (``0 <= o < model.n_obs``), which all models here have; a model
with a large observation space would need a hashed child table instead.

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
        n_tree_nodes: history nodes in the tree after the search (reused ones included).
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
        self.reset()

    # -- tree storage ---------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the tree (the next search starts from an empty one)."""
        self._alloc(1024)
        self.sizes = np.array([1, 0], dtype=np.int64)  # (vnodes, qnodes); vnode 0 = root
        self.v_count[0] = 0
        self.v_first_q[0] = -1

    def _alloc(self, v_cap: int) -> None:
        self.v_count = np.zeros(v_cap, dtype=np.int64)
        self.v_first_q = np.full(v_cap, -1, dtype=np.int64)
        q_cap = v_cap * self.n_actions
        self.q_count = np.zeros(q_cap, dtype=np.int64)
        self.q_value = np.zeros(q_cap, dtype=np.float64)
        self.q_child = np.full(q_cap * self.n_obs, -1, dtype=np.int64)

    def _reserve(self, n_sims: int) -> None:
        need_v = int(self.sizes[0]) + n_sims + 1
        if need_v <= self.v_count.shape[0]:
            return
        cap = max(need_v, 2 * self.v_count.shape[0])
        old = (self.v_count, self.v_first_q, self.q_count, self.q_value, self.q_child)
        self._alloc(cap)
        nv, nq = int(self.sizes[0]), int(self.sizes[1])
        self.v_count[:nv] = old[0][:nv]
        self.v_first_q[:nv] = old[1][:nv]
        self.q_count[:nq] = old[2][:nq]
        self.q_value[:nq] = old[3][:nq]
        self.q_child[: nq * self.n_obs] = old[4][: nq * self.n_obs]

    @property
    def n_tree_nodes(self) -> int:
        return int(self.sizes[0])

    # -- search ---------------------------------------------------------------------------------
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
        self._reserve(1)
        if self.v_first_q[0] < 0:
            s0 = root_states[_draw_root(root_states, cdf, self._rng)]
            _expand(self.params, 0, s0, self.v_first_q, self.q_count, self.q_value, self.q_child, self.sizes)
        cfg = self.config
        n_done = 0
        if cfg.time_budget_s is None:
            self._reserve(cfg.n_simulations)
            self._run(root_states, cdf, cfg.n_simulations)
            n_done = cfg.n_simulations
        else:
            deadline = t0 + cfg.time_budget_s
            while True:
                self._reserve(TIME_BATCH)
                self._run(root_states, cdf, TIME_BATCH)
                n_done += TIME_BATCH
                if time.perf_counter() >= deadline:
                    break
        a = int(_greedy(self.v_first_q, self.q_count, self.q_value, self.n_actions, self._rng))
        first = int(self.v_first_q[0])
        counts = self.q_count[first : first + self.n_actions].copy()
        values = np.where(counts > 0, self.q_value[first : first + self.n_actions], np.nan)
        return SearchResult(
            action=a,
            value=float(self.q_value[first + a]),
            simulations=n_done,
            seconds=time.perf_counter() - t0,
            n_tree_nodes=self.n_tree_nodes,
            action_values=values,
            action_visits=counts,
        )

    def _run(self, root_states: np.ndarray, cdf: np.ndarray, n: int) -> None:
        _simulate(
            self.params, root_states, cdf, n,
            self.v_count, self.v_first_q, self.q_count, self.q_value, self.q_child, self.sizes,
            self._path_v, self._path_q, self._path_r,
            self.config.gamma, self.c, self.max_depth, self._rng,
        )  # fmt: skip

    def advance(self, action: int, observation: int) -> bool:
        """After the real (action, observation): keep the subtree below it (if configured and present).

        Returns True when a subtree was reused; otherwise the tree is reset.
        """
        if not self.config.reuse_tree or self.v_first_q[0] < 0:
            self.reset()
            return False
        q = int(self.v_first_q[0]) + int(action)
        child = int(self.q_child[q * self.n_obs + int(observation)])
        if child < 0 or self.v_first_q[child] < 0:
            self.reset()
            return False
        old = (self.v_count, self.v_first_q, self.q_count, self.q_value, self.q_child)
        self._alloc(self.v_count.shape[0])
        _compact(child, self.n_actions, self.n_obs, *old,
                 self.v_count, self.v_first_q, self.q_count, self.q_value, self.q_child, self.sizes)  # fmt: skip
        return True


# -- compiled kernels ---------------------------------------------------------------------------


@njit(cache=True)
def _draw_root(root_states, cdf, rng):
    if cdf.shape[0] == 0:
        return randint(rng, root_states.shape[0])
    i = np.searchsorted(cdf, uniform(rng) * cdf[-1], side="right")
    return min(i, cdf.shape[0] - 1)


@njit(cache=True)
def _expand(model, v, s, v_first_q, q_count, q_value, q_child, sizes):
    n_actions = model.n_actions
    n_obs = model.n_obs
    first = sizes[1]
    sizes[1] += n_actions
    v_first_q[v] = first
    for a in range(n_actions):
        q = first + a
        q_count[q] = 0 if model.is_legal(s, a) else -1
        q_value[q] = 0.0
        for o in range(n_obs):
            q_child[q * n_obs + o] = -1


@njit(cache=True, inline="always")
def _ucb(v, v_count, v_first_q, q_count, q_value, n_actions, c, rng):
    first = v_first_q[v]
    c_root_log_n = c * np.sqrt(np.log(v_count[v])) if v_count[v] > 0 else 0.0
    best = -np.inf
    best_a = -1
    n_best = 0
    for a in range(n_actions):
        n = q_count[first + a]
        if n < 0:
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
    first = v_first_q[0]
    best = -np.inf
    best_a = -1
    n_best = 0
    for a in range(n_actions):
        if q_count[first + a] <= 0:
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
        if q_count[first + a] >= 0:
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
def _simulate(model, root_states, cdf, n_sims, v_count, v_first_q, q_count, q_value, q_child, sizes,
              path_v, path_q, path_r, gamma, c, max_depth, rng):  # fmt: skip
    n_actions = model.n_actions
    n_obs = model.n_obs
    for _ in range(n_sims):
        s = root_states[_draw_root(root_states, cdf, rng)]
        model.begin_simulation()
        v = 0
        depth = 0
        n_path = 0
        tail = 0.0
        while True:
            if v_first_q[v] < 0:
                # A history new to the tree: add its action nodes, estimate it by a rollout.
                _expand(model, v, s, v_first_q, q_count, q_value, q_child, sizes)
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
            child = q_child[q * n_obs + o]
            if child < 0:
                child = sizes[0]
                sizes[0] += 1
                v_count[child] = 0
                v_first_q[child] = -1
                q_child[q * n_obs + o] = child
            v = child
        g = tail
        for k in range(n_path - 1, -1, -1):
            g = path_r[k] + gamma * g
            v_count[path_v[k]] += 1
            q = path_q[k]
            q_count[q] += 1
            q_value[q] += (g - q_value[q]) / q_count[q]


@njit(cache=True)
def _compact(root, n_actions, n_obs, v_count, v_first_q, q_count, q_value, q_child,
             nv_count, nv_first_q, nq_count, nq_value, nq_child, sizes):  # fmt: skip
    """Copy the subtree under vnode `root` into the n* arrays (breadth first), `root` becoming 0."""
    queue = np.empty(sizes[0], dtype=np.int64)  # old vnode ids in new-id order
    queue[0] = root
    head = 0
    n_v = 1
    n_q = 0
    while head < n_v:
        old = queue[head]
        new = head
        head += 1
        nv_count[new] = v_count[old]
        if v_first_q[old] < 0:
            nv_first_q[new] = -1
            continue
        nv_first_q[new] = n_q
        for a in range(n_actions):
            oq = v_first_q[old] + a
            nq = n_q + a
            nq_count[nq] = q_count[oq]
            nq_value[nq] = q_value[oq]
            for o in range(n_obs):
                ch = q_child[oq * n_obs + o]
                if ch >= 0:
                    queue[n_v] = ch
                    nq_child[nq * n_obs + o] = n_v
                    n_v += 1
                else:
                    nq_child[nq * n_obs + o] = -1
        n_q += n_actions
    sizes[0] = n_v
    sizes[1] = n_q


# -- particle belief ----------------------------------------------------------------------------


def update_particles(
    model: Model, particles: np.ndarray, action: int, observation: int, n_out: int, max_tries: int,
    reinvigorate: bool, rng: np.ndarray,
) -> tuple[np.ndarray, int, int]:  # fmt: skip
    """POMCP's particle filter after the real (action, observation).

    Rejection sampling: draw a particle, step it with `action`, keep the successor if its simulated
    observation equals the real one, until `n_out` are kept or `max_tries` draws are spent. If that
    leaves the belief thin (fewer than `n_out`) and `reinvigorate`, fill up with local
    transformations of kept particles (``model.perturb``) consistent with the observation
    (``model.consistent``), within another `max_tries` draws; then with copies of kept particles.

    Returns (particles int64 (n_out,) — meaningless where n_kept == 0 —, n_kept by rejection,
    n_reinvigorated).
    """
    out, n_kept, n_reinv = _update_particles(
        model.params, np.ascontiguousarray(particles, dtype=np.int64), int(action), int(observation),
        int(n_out), int(max_tries), bool(reinvigorate), state_address(rng),
    )  # fmt: skip
    return out, int(n_kept), int(n_reinv)


@njit(cache=True)
def _update_particles(model, particles, action, observation, n_out, max_tries, reinvigorate, rng):
    out = np.empty(n_out, dtype=np.int64)
    n = 0
    tries = 0
    n_in = particles.shape[0]
    while n < n_out and tries < max_tries:
        tries += 1
        model.begin_simulation()
        s2, o, r, term = model.step(particles[randint(rng, n_in)], action, rng)
        if o == observation:
            out[n] = s2
            n += 1
    n_kept = n
    if n_kept == 0:
        return out, 0, 0
    if reinvigorate:
        tries = 0
        while n < n_out and tries < max_tries:
            tries += 1
            s = model.perturb(out[randint(rng, n_kept)], rng)
            if model.consistent(s, action, observation, rng):
                out[n] = s
                n += 1
    n_reinv = n - n_kept
    while n < n_out:
        out[n] = out[randint(rng, n_kept)]
        n += 1
    return out, n_kept, n_reinv


def env_step(model: Model, state: int, action: int, rng: np.ndarray) -> tuple[int, int, float, bool]:
    """One real transition of a simulated environment that follows the model (tests, validation).

    Returns (next_state, observation, reward, terminal).
    """
    s, o, r, t = _env_step(model.params, int(state), int(action), state_address(rng))
    return int(s), int(o), float(r), bool(t)


@njit(cache=True)
def _env_step(model, state, action, rng):
    model.begin_simulation()
    return model.step(state, action, rng)


def propagate(model: Model, particles: np.ndarray, action: int, rng: np.ndarray) -> np.ndarray:
    """Each particle stepped with `action`, not conditioned on any observation (belief recovery)."""
    return _propagate(model.params, np.ascontiguousarray(particles, dtype=np.int64), int(action), state_address(rng))


@njit(cache=True)
def _propagate(model, particles, action, rng):
    out = np.empty_like(particles)
    for i in range(particles.shape[0]):
        model.begin_simulation()
        out[i] = model.step(particles[i], action, rng)[0]
    return out
