"""The POMCP search tree's storage: a struct of arrays, its layout, growth and re-rooting.

The tree alternates history nodes ("vnodes": N(h)) and action nodes ("qnodes": N(ha), V(ha)); an
action node's children are the history nodes hao, one per observation o. Layout, one array per
column:

    vnode v:  v_count[v]   N(h)
              v_first_q[v] its action nodes are v_first_q[v] + a; UNEXPANDED until added
              v_size[v]    history nodes in the subtree of v, v included (the live count)
    qnode q:  q_count[q]   N(ha); ILLEGAL for an action the model forbids in this history
              q_value[q]   V(ha)
              q_child[child_slot(q, n_obs, o)]  the vnode hao; NO_CHILD until o was seen after a
    sizes[N_VNODES], sizes[N_QNODES]  slots in use, garbage included (an array, so compiled code
              grows it in place)

The root is always vnode ROOT and, once expanded, its action nodes are qnodes 0..A-1. The arrays
are sized ahead of each batch of simulations (one simulation adds at most one history node and
one expansion), so the compiled search loop never allocates; entries beyond the slots in use are
never read before the search writes them (a new history node and an expansion initialise their
entries), so the arrays are allocated uninitialised.

Reusing the subtree after the real (a, o) (`SearchTree.reroot`) is lazy: the history node hao
and its action nodes move into the root's slots (ROOT, qnodes 0..A-1) and the rest of the old tree
stays where it was, unreachable garbage. Only when the pool lacks room for the next search are
the live nodes copied (`_compact`, breadth first) into a second set of arrays, which then swaps
with the first; a compaction sizes the pool to `HEADROOM` times what the live tree and the next
search need, so it comes every few steps rather than every step (the copy was most of the belief
update's time: benchmarks/planner.py). Node ids are storage only (the search reads the tree's
structure, never compares ids), so where a node lies changes no action and no random draw.

Observations are small integers (``0 <= o < model.n_obs``), which all models here have; a model
with a large observation space would need a hashed child table instead.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from planning.entry import entry_point

#: the root history node
ROOT = 0
#: slots of `SearchTree.sizes`: history nodes, action nodes in use
N_VNODES, N_QNODES = 0, 1
#: `v_first_q` of a history node whose action nodes are not yet added
UNEXPANDED = -1
#: `q_child` of an observation not yet seen after the action
NO_CHILD = -1
#: `q_count` of an action the model declares illegal in the node's history
ILLEGAL = -1
#: history nodes allocated for a fresh tree (it grows as needed)
INITIAL_CAPACITY = 1024
#: after a compaction the pool holds at least this many times (live nodes + the room asked for),
#: so that the garbage of lazy re-roots fills it only after a few steps (memory: two pools of
#: ~150 bytes per history node; 4 costs ~5 MB at 1024 simulations a step)
HEADROOM = 4


@njit(cache=True, inline="always")
def child_slot(q, n_obs, o):
    """Index into `q_child` of the history node reached from action node `q` by observation `o`."""
    return q * n_obs + o


# The sentinels are negative and real node indices and counts never are, so the tests below
# compare with 0: the same meaning as ``== UNEXPANDED`` etc., and measurably faster in the search
# loop (the compiled ``< 0`` is the code the engine had before these names existed).


@njit(cache=True, inline="always")
def is_absent(node):
    """Whether a `v_first_q` or `q_child` entry is UNEXPANDED or NO_CHILD rather than a node."""
    return node < 0


@njit(cache=True, inline="always")
def is_illegal(count):
    """Whether a `q_count` entry is ILLEGAL rather than a visit count."""
    return count < 0


class SearchTree:
    """The arrays of one search tree over a model with `n_actions` actions and `n_obs` observations."""

    def __init__(self, n_actions: int, n_obs: int):
        self.n_actions = n_actions
        self.n_obs = n_obs
        self._alloc(INITIAL_CAPACITY)
        self.reset()

    def reset(self) -> None:
        """Empty the tree: only the root, not expanded (the arrays are kept: unused slots are never read)."""
        self.sizes = np.zeros(2, dtype=np.int64)
        self.sizes[N_VNODES] = 1
        self.v_count[ROOT] = 0
        self.v_first_q[ROOT] = UNEXPANDED
        self.v_size[ROOT] = 1

    def _alloc(self, v_cap: int) -> None:
        """A fresh pool of `v_cap` history nodes, uninitialised (see the module doc); drops the spare."""
        self.v_count = np.empty(v_cap, dtype=np.int64)
        self.v_first_q = np.empty(v_cap, dtype=np.int64)
        self.v_size = np.empty(v_cap, dtype=np.int64)
        q_cap = v_cap * self.n_actions
        self.q_count = np.empty(q_cap, dtype=np.int64)
        self.q_value = np.empty(q_cap, dtype=np.float64)
        self.q_child = np.empty(q_cap * self.n_obs, dtype=np.int64)
        self._spare: tuple[np.ndarray, ...] | None = None  # the other pool of this capacity, for `_compact`

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(v_count, v_first_q, v_size, q_count, q_value, q_child, sizes): the order the kernels take them."""
        return self.v_count, self.v_first_q, self.v_size, self.q_count, self.q_value, self.q_child, self.sizes

    @property
    def capacity(self) -> int:
        """History node slots in the pool."""
        return self.v_count.shape[0]

    @property
    def n_vnodes(self) -> int:
        """History nodes in the tree (reachable from the root; garbage not counted)."""
        return int(self.v_size[ROOT])

    @property
    def root_expanded(self) -> bool:
        return bool(self.v_first_q[ROOT] != UNEXPANDED)

    def reserve(self, n_sims: int) -> None:
        """Make room (compacting, and growing if needed) so that `n_sims` more simulations fit."""
        if self.sizes[N_VNODES] + n_sims + 1 > self.capacity:
            self._compact_from(ROOT, n_sims)

    def reroot(self, action: int, observation: int, room: int = 0) -> bool:
        """Keep only the subtree below the root's (action, observation), its history node the new root.

        `room`: simulations the next search will run (0 if unknown); when the pool lacks room for
        them, the live nodes are compacted now rather than in the search. Returns False (and
        leaves the tree as it is) when that node is absent or not expanded.
        """
        promote, _ = self._entry_points()
        lazy = bool(self.sizes[N_VNODES] + room + 1 <= self.capacity)
        child = promote(action, observation, lazy, self.n_actions, self.n_obs, *self.arrays()[:-1])
        if child < 0:
            return False
        if not lazy:
            self._compact_from(child, room)
        return True

    def _compact_from(self, root: int, room: int) -> None:
        """Copy the live subtree under `root` into a pool with room for `room` more simulations
        and at least `HEADROOM` times what both need (the spare pool, or a larger fresh one)."""
        live = int(self.v_size[root])
        cap = self.capacity
        while HEADROOM * (live + room + 1) > cap:
            cap *= 2
        old = self.arrays()[:-1]
        if cap == self.capacity and self._spare is not None:
            self.v_count, self.v_first_q, self.v_size, self.q_count, self.q_value, self.q_child = self._spare
        else:
            self._alloc(cap)
        _, compact = self._entry_points()
        compact(root, self.n_actions, self.n_obs, *old, *self.arrays())
        self._spare = old if cap == old[0].shape[0] else None

    def _entry_points(self) -> tuple:
        """(`_promote`, `_compact`) compiled for the tree's argument types: the arrays are always
        the ones `_alloc` makes (int64 / float64, 1-D, C order), the rest ints and a bool, so one
        pair serves every tree of the process (resolving it costs ~0.7 ms, a planner per episode
        paid that on its first update: `planning.entry`)."""
        global _KERNELS
        if _KERNELS is None:
            arrs = self.arrays()[:-1]
            _KERNELS = (
                entry_point(_promote, 0, 0, True, self.n_actions, self.n_obs, *arrs),
                entry_point(_compact, 0, self.n_actions, self.n_obs, *arrs, *self.arrays()),
            )
        return _KERNELS


#: the process's compiled `_promote` and `_compact` (`SearchTree._entry_points`)
_KERNELS: tuple | None = None


@njit(cache=True)
def _promote(action, observation, move, n_actions, n_obs, v_count, v_first_q, v_size, q_count, q_value, q_child):
    """The root's (action, observation) child, or -1 when it is absent or not expanded (then
    nothing changes). With `move`, the lazy re-root: the child and its action nodes move into the
    root's slots (ROOT, qnodes 0..A-1); the rest of the old tree stays, unreachable garbage."""
    if is_absent(v_first_q[ROOT]):
        return -1
    child = q_child[child_slot(v_first_q[ROOT] + action, n_obs, observation)]
    if is_absent(child) or is_absent(v_first_q[child]):
        return -1
    if not move:
        return child
    first = v_first_q[child]  # >= n_actions: the root's own action nodes are 0..A-1, no overlap
    v_count[ROOT] = v_count[child]
    v_size[ROOT] = v_size[child]
    v_first_q[ROOT] = 0
    for a in range(n_actions):
        q_count[a] = q_count[first + a]
        q_value[a] = q_value[first + a]
        for o in range(n_obs):
            q_child[child_slot(a, n_obs, o)] = q_child[child_slot(first + a, n_obs, o)]
    return child


@njit(cache=True)
def expand(model, v, s, v_first_q, q_count, q_value, q_child, sizes):
    """Add the action nodes of history node `v`, whose state is `s` (illegal ones marked ILLEGAL)."""
    n_actions = model.n_actions
    n_obs = model.n_obs
    first = sizes[N_QNODES]
    sizes[N_QNODES] += n_actions
    v_first_q[v] = first
    for a in range(n_actions):
        q = first + a
        q_count[q] = 0 if model.is_legal(s, a) else ILLEGAL
        q_value[q] = 0.0
        for o in range(n_obs):
            q_child[child_slot(q, n_obs, o)] = NO_CHILD


@njit(cache=True)
def _compact(root, n_actions, n_obs, v_count, v_first_q, v_size, q_count, q_value, q_child,
             nv_count, nv_first_q, nv_size, nq_count, nq_value, nq_child, sizes):  # fmt: skip
    """Copy the subtree under vnode `root` into the n* arrays (breadth first), `root` becoming ROOT."""
    queue = np.empty(sizes[N_VNODES], dtype=np.int64)  # old vnode ids in new-id order
    queue[ROOT] = root
    head = 0
    n_v = 1
    n_q = 0
    while head < n_v:
        old = queue[head]
        new = head
        head += 1
        nv_count[new] = v_count[old]
        nv_size[new] = v_size[old]
        if is_absent(v_first_q[old]):
            nv_first_q[new] = UNEXPANDED
            continue
        nv_first_q[new] = n_q
        for a in range(n_actions):
            oq = v_first_q[old] + a
            nq = n_q + a
            nq_count[nq] = q_count[oq]
            nq_value[nq] = q_value[oq]
            for o in range(n_obs):
                ch = q_child[child_slot(oq, n_obs, o)]
                if not is_absent(ch):
                    queue[n_v] = ch
                    nq_child[child_slot(nq, n_obs, o)] = n_v
                    n_v += 1
                else:
                    nq_child[child_slot(nq, n_obs, o)] = NO_CHILD
        n_q += n_actions
    sizes[N_VNODES] = n_v
    sizes[N_QNODES] = n_q
