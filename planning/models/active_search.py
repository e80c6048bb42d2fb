"""The active visual search POMDP of the POMP paper (Wang et al., BMVC 2020, section 3.1).

State: the agent's pose (a node of the pose graph), the target's candidate cell (a column of
the visibility matrix) and the set of poses visited in this run. Actions: the pose graph's moves
(`PlannerConfig.actions`; a blocked move stays in place). A step moves on the graph; if the new
pose sees the target cell and the detector fires, the reward is `found_reward` and the episode
ends; otherwise the reward is `step_reward`, or `revisit_reward` when the new pose was visited
before in this run (a blocked move is thus a revisit). Observation: 1 if the detector reports the
target from the new pose, else 0, with P(0 | seen) = miss and P(1 | not seen) = false positive
(both 0: the paper's deterministic model, observation = seen); with error rates, a revisited pose
observes 0 and finds nothing (AVD's frames are fixed: its frame says what it said before).

State packing (int64): ``pose << POSE_SHIFT | target`` (`pack_state`, `state_pose`,
`state_target`; poses and candidate columns below 2**31). "Does pose p see cell t" is one bit of
a dense N × K bitset (N·K/8 bytes: 1.1 MB for 1716 poses × 5342 cells), read in a few
nanoseconds; above `BITSET_MAX_BYTES` the model falls back to a binary search in the CSR row. The
visited set is history, not state: the real run's visited poses (`real_visited`) plus, per
simulation, a stamp ``stamp[pose] == sim_id`` for the poses this simulation visited, so starting
a simulation is one increment and never clears an array.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from mapping.posegraph import PoseGraph
from mapping.visibility import VisibilityCache
from planning.config import DetectorModelConfig, RewardConfig
from planning.entry import array_kind, entry_point
from planning.models.base import Model, bind
from planning.rawptr import RawArray, i32p, i64p, store, u8p, u64p
from planning.rng import randint, state_address, uniform

ROLLOUT_POLICIES = ("random", "unvisited")
#: largest visibility bitset the model builds, bytes (beyond it: binary search in the CSR rows)
BITSET_MAX_BYTES = 256 * 2**20
#: a state's pose sits in its high bits, above this many bits of target column
POSE_SHIFT = 32
#: the target column's bits of a state
TARGET_MASK = (1 << POSE_SHIFT) - 1
#: poses and candidate columns must be below this (a packed state stays a non-negative int64)
MAX_INDEX = 1 << (POSE_SHIFT - 1)


class ActiveSearchParams(NamedTuple):
    """Compiled view of `ActiveSearch` (array fields are their `planning.rawptr.address` handles)."""

    n_actions: int
    n_obs: int
    n_poses: int
    n_candidates: int
    transitions: RawArray  # int32 (N, A) next pose per action, blocked = stay
    indptr: RawArray  # int64 (N+1,) visibility CSR row pointers
    indices: RawArray  # int32 (nnz,) candidate columns seen from each pose, ascending per row
    use_bitset: bool
    bitset: RawArray  # uint64 (N, words) bit t of row p set if pose p sees column t
    words: int  # uint64 words per bitset row
    found_reward: float
    step_reward: float
    revisit_reward: float
    miss_probability: float
    false_positive_probability: float
    deterministic: bool
    unvisited_rollout: bool
    real_visited: RawArray  # uint8 (N,) 1 for poses visited in the real run
    stamp: RawArray  # int64 (N,) simulation id that last visited each pose
    sim_id: RawArray  # int64 (1,) id of the current simulation


class ActiveSearch(Model):
    """The active-search model over a pose graph and a visibility cache."""

    def __init__(
        self,
        transitions: np.ndarray,
        visibility: VisibilityCache,
        rewards: RewardConfig = RewardConfig(),
        detector: DetectorModelConfig = DetectorModelConfig(),
        rollout_policy: str = "random",
    ):
        """
        Args:
            transitions: int (N, A) next pose of each pose and action, a blocked move = stay
                (`PoseGraph.transitions`).
            visibility: which candidate cells each pose sees (N rows).
        """
        super().__init__()
        if rollout_policy not in ROLLOUT_POLICIES:
            raise ValueError(f"rollout_policy {rollout_policy!r} is not one of {ROLLOUT_POLICIES}")
        self.transitions = np.ascontiguousarray(transitions, dtype=np.int32)
        n, a = self.transitions.shape
        if visibility.n_poses != n:
            raise ValueError(f"the visibility cache has {visibility.n_poses} poses, the pose graph {n}")
        if n == 0 or visibility.n_candidates == 0:
            raise ValueError("the active-search model needs at least one pose and one candidate cell")
        if self.transitions.min() < 0 or self.transitions.max() >= n:
            raise ValueError("transitions must name poses 0..N-1 (blocked moves as staying in place)")
        self.visibility = visibility
        self.indptr = np.ascontiguousarray(visibility.indptr, dtype=np.int64)
        self.indices = np.ascontiguousarray(visibility.indices, dtype=np.int32)
        if self.indices.size == 0:
            self.indices = np.zeros(1, dtype=np.int32)  # a valid address; never read (all rows empty)
        k = visibility.n_candidates
        if k >= MAX_INDEX or n >= MAX_INDEX:
            raise ValueError("the active-search model supports fewer than 2**31 poses and candidate cells")
        words = (k + 63) // 64
        use_bitset = n * words * 8 <= BITSET_MAX_BYTES
        self.bitset = _bitset(self.indptr, self.indices, n, words) if use_bitset else np.zeros(1, dtype=np.uint64)
        self.real_visited = np.zeros(n, dtype=np.uint8)
        self._rng: np.ndarray | None = None  # the last generator `filter_targets` drew from, and its address
        self._rng_address: RawArray = 0
        self.reward_range = float(rewards.found_reward - min(rewards.step_reward, rewards.revisit_reward))
        own = self._own
        self.params = ActiveSearchParams(
            n_actions=a,
            n_obs=2,
            n_poses=n,
            n_candidates=visibility.n_candidates,
            transitions=own(self.transitions),
            indptr=own(self.indptr),
            indices=own(self.indices),
            use_bitset=use_bitset,
            bitset=own(self.bitset),
            words=words,
            found_reward=float(rewards.found_reward),
            step_reward=float(rewards.step_reward),
            revisit_reward=float(rewards.revisit_reward),
            miss_probability=float(detector.miss_probability),
            false_positive_probability=float(detector.false_positive_probability),
            deterministic=detector.miss_probability == 0 and detector.false_positive_probability == 0,
            unvisited_rollout=rollout_policy == "unvisited",
            real_visited=own(self.real_visited),
            stamp=own(np.full(n, -1, dtype=np.int64)),
            sim_id=own(np.zeros(1, dtype=np.int64)),
        )

        # what numba's type of `params` depends on (its fields' Python types; the checked mode is
        # process-wide), so models of one process share `_filter_targets`' entry points
        self._params_kind = tuple(type(v) for v in self.params)

    @classmethod
    def from_pose_graph(cls, pose_graph: PoseGraph, visibility: VisibilityCache, actions: tuple[str, ...], **kw) -> "ActiveSearch":
        return cls(pose_graph.transitions(actions), visibility, **kw)

    def state(self, pose: int, target: int) -> int:
        """The packed state of the agent at `pose` with the target in column `target`."""
        return int(pack_state.py_func(int(pose), int(target)))

    def states(self, pose: int, targets: np.ndarray) -> np.ndarray:
        """int64 packed states of `pose` with each of `targets`."""
        return pack_state.py_func(np.int64(pose), np.asarray(targets, dtype=np.int64))

    def visit(self, pose: int) -> None:
        """Mark a pose visited by the real run."""
        self.real_visited[pose] = 1

    def reset_history(self) -> None:
        self.real_visited[:] = 0

    def filter_targets(self, targets: np.ndarray, pose: int, observation: int, n_out: int, max_tries: int,
                       rng: np.ndarray, refill: np.ndarray | None = None) -> tuple[np.ndarray, int]:  # fmt: skip
        """POMCP's rejection filter on target particles after `observation` at `pose`.

        `refill`: optional float64 (K,) non-negative weights (the exact posterior): the particles
        the filter did not keep are then drawn from it, as `planning.rng.sample_categorical` draws
        them (the same draws from `rng`), in the same compiled call.
        Returns (int64 (n_out,) particles, n_kept); without `refill` only the first n_kept are
        meaningful.
        """
        if refill is None:
            refill = _NO_REFILL
        if rng is not self._rng:  # an address stays valid while its array lives: keep both (`state_address` costs ~4 µs)
            self._rng, self._rng_address = rng, state_address(rng)
        args = (self.params, targets, int(pose), int(observation), int(n_out), int(max_tries), refill, self._rng_address)
        kind = (self._params_kind, array_kind(targets), array_kind(refill))
        f = _FILTERS.get(kind)
        if f is None:  # the other arguments are ints (`planning.entry`)
            f = _FILTERS[kind] = entry_point(_filter_targets, *args)
        out, n_kept = f(*args)
        if n_kept < 0:
            raise ValueError("sample_categorical needs weights with a positive sum")
        return out, n_kept


#: `refill` of a filter that leaves the rejected particles unfilled
_NO_REFILL = np.zeros(0, dtype=np.float64)
#: `_filter_targets`' compiled entry points by argument kinds, shared by the models of the process
#: (resolving one costs ~0.3 ms, and the planner makes a model per episode: `planning.entry`)
_FILTERS: dict = {}


@njit(cache=True, inline="always")
def pack_state(pose, target):
    """The state of the agent at `pose` with the target in column `target` (also on numpy arrays,
    through ``pack_state.py_func``)."""
    return (pose << POSE_SHIFT) | target


@njit(cache=True, inline="always")
def state_pose(s):
    """The agent's pose in state `s`."""
    return s >> POSE_SHIFT


@njit(cache=True, inline="always")
def state_target(s):
    """The target's candidate column in state `s`."""
    return s & TARGET_MASK


@njit(cache=True)
def _bitset(indptr, indices, n, words):
    bits = np.zeros(n * words, dtype=np.uint64)
    for p in range(n):
        for j in range(indptr[p], indptr[p + 1]):
            t = indices[j]
            bits[p * words + (t >> 6)] |= np.uint64(1) << np.uint64(t & 63)
    return bits


@njit(cache=True, inline="always")
def sees(m, pose, target):
    """Whether `pose` sees candidate column `target` (a bit of the bitset, or a binary search)."""
    if m.use_bitset:
        word = u64p(m.bitset)[pose * m.words + (target >> 6)]
        return (word >> np.uint64(target & 63)) & np.uint64(1) != 0
    lo = i64p(m.indptr)[pose]
    hi = i64p(m.indptr)[pose + 1]
    cols = i32p(m.indices)
    while lo < hi:
        mid = (lo + hi) >> 1
        c = cols[mid]
        if c < target:
            lo = mid + 1
        elif c > target:
            hi = mid
        else:
            return True
    return False


@njit(cache=True, inline="always")
def _detect(m, seen, rng):
    if m.deterministic:
        return 1 if seen else 0
    u = uniform(rng)
    if seen:
        return 1 if u >= m.miss_probability else 0
    return 1 if u < m.false_positive_probability else 0


@njit(cache=True, inline="always")
def avs_step(m, s, a, rng):
    pose = state_pose(s)
    target = state_target(s)
    nxt = np.int64(i32p(m.transitions)[pose * m.n_actions + a])
    s2 = pack_state(nxt, target)
    sid = i64p(m.sim_id)[0]
    stamp = i64p(m.stamp)
    revisit = u8p(m.real_visited)[nxt] != 0 or stamp[nxt] == sid
    if revisit and not m.deterministic:
        # AVD's frames are fixed: a pose stood on before shows the frame it showed then, which was
        # silent (a detection would have ended this simulation; the real run's were accounted for),
        # so a revisit draws no new detection. (Deterministic: the draw is that frame's anyway.)
        return s2, 0, m.revisit_reward, False
    seen = sees(m, nxt, target)
    o = _detect(m, seen, rng)
    if seen and o == 1:
        return s2, o, m.found_reward, True
    store(stamp, nxt, sid)
    return s2, o, (m.revisit_reward if revisit else m.step_reward), False


@njit(cache=True, inline="always")
def avs_rollout_action(m, s, rng):
    if not m.unvisited_rollout:
        return randint(rng, m.n_actions)
    pose = state_pose(s)
    sid = i64p(m.sim_id)[0]
    n_new = 0
    pick = -1
    for a in range(m.n_actions):
        nxt = i32p(m.transitions)[pose * m.n_actions + a]
        if u8p(m.real_visited)[nxt] == 0 and i64p(m.stamp)[nxt] != sid:
            n_new += 1
            if randint(rng, n_new) == 0:  # reservoir sampling: uniform over the new ones
                pick = a
    return pick if pick >= 0 else randint(rng, m.n_actions)


@njit(cache=True, inline="always")
def avs_is_legal(m, s, a):
    return True


@njit(cache=True, inline="always")
def avs_begin_simulation(m):
    p = i64p(m.sim_id)
    store(p, 0, p[0] + 1)


@njit(cache=True, inline="always")
def avs_perturb(m, s, rng):
    return pack_state(state_pose(s), randint(rng, m.n_candidates))  # the same pose, a random target


@njit(cache=True, inline="always")
def avs_consistent(m, s, a, o, rng):
    return _detect(m, sees(m, state_pose(s), state_target(s)), rng) == o


@njit(cache=True)
def _filter_targets(m, targets, pose, observation, n_out, max_tries, refill, rng):
    """The rejection filter, then (with a non-empty `refill`) the rest drawn from `refill` as
    `planning.rng._sample_cdf` draws (n_kept -1 when `refill` sums to zero: nothing drawn)."""
    out = np.empty(n_out, dtype=np.int64)
    n = 0
    tries = 0
    while n < n_out and tries < max_tries:
        tries += 1
        t = targets[randint(rng, targets.shape[0])]
        if _detect(m, sees(m, pose, t), rng) == observation:
            out[n] = t
            n += 1
    if refill.shape[0] == 0 or n == n_out:
        return out, n
    cdf = np.cumsum(refill)  # sequential, as numpy's: the same bits
    last = cdf.shape[0] - 1
    if not cdf[last] > 0:
        return out, -1
    for i in range(n, n_out):
        out[i] = min(np.searchsorted(cdf, uniform(rng) * cdf[last], side="right"), last)
    return out, n


bind(
    ActiveSearchParams,
    step=avs_step,
    rollout_action=avs_rollout_action,
    is_legal=avs_is_legal,
    begin_simulation=avs_begin_simulation,
    perturb=avs_perturb,
    consistent=avs_consistent,
)
