"""The POMCP search tree's storage: a struct of arrays, its layout, growth and re-rooting.

The tree alternates history nodes ("vnodes": N(h)) and action nodes ("qnodes": N(ha), V(ha)); an
action node's children are the history nodes hao, one per observation o. Layout, one array per
column:

    vnode v:  v_count[v]   N(h)
              v_first_q[v] its action nodes are v_first_q[v] + a; UNEXPANDED until added
    qnode q:  q_count[q]   N(ha); ILLEGAL for an action the model forbids in this history
              q_value[q]   V(ha)
              q_child[child_slot(q, n_obs, o)]  the vnode hao; NO_CHILD until o was seen after a
    sizes[N_VNODES], sizes[N_QNODES]  nodes in use (an array, so compiled code grows it in place)

The root is always vnode ROOT. The arrays are sized ahead of each batch of simulations (one
simulation adds at most one history node and one expansion), so the compiled search loop never
allocates. Reusing the subtree after the real (a, o) copies it into a second set of arrays of the
same capacity, hao becoming the new root; the two sets then swap, so a step allocates nothing
(entries beyond the nodes in use are never read before the search writes them: a new history node
and an expansion initialise their entries).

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
        self._compact = None  # `_compact`'s compiled entry point, once known
        self.reset()

    def reset(self) -> None:
        """Empty the tree: only the root, not expanded."""
        self._alloc(INITIAL_CAPACITY)
        self._spare: tuple[np.ndarray, ...] | None = None  # the other set of arrays, for `reroot`
        self.sizes = np.zeros(2, dtype=np.int64)
        self.sizes[N_VNODES] = 1
        self.v_count[ROOT] = 0
        self.v_first_q[ROOT] = UNEXPANDED

    def _alloc(self, v_cap: int) -> None:
        self.v_count = np.zeros(v_cap, dtype=np.int64)
        self.v_first_q = np.full(v_cap, UNEXPANDED, dtype=np.int64)
        q_cap = v_cap * self.n_actions
        self.q_count = np.zeros(q_cap, dtype=np.int64)
        self.q_value = np.zeros(q_cap, dtype=np.float64)
        self.q_child = np.full(q_cap * self.n_obs, NO_CHILD, dtype=np.int64)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """(v_count, v_first_q, q_count, q_value, q_child, sizes): the order the kernels take them."""
        return self.v_count, self.v_first_q, self.q_count, self.q_value, self.q_child, self.sizes

    @property
    def n_vnodes(self) -> int:
        """History nodes in use."""
        return int(self.sizes[N_VNODES])

    @property
    def root_expanded(self) -> bool:
        return bool(self.v_first_q[ROOT] != UNEXPANDED)

    def reserve(self, n_sims: int) -> None:
        """Grow the arrays (at least doubling) so that `n_sims` more simulations fit."""
        need_v = self.n_vnodes + n_sims + 1
        if need_v <= self.v_count.shape[0]:
            return
        cap = max(need_v, 2 * self.v_count.shape[0])
        old = self.arrays()
        self._alloc(cap)
        nv, nq = self.n_vnodes, int(self.sizes[N_QNODES])
        self.v_count[:nv] = old[0][:nv]
        self.v_first_q[:nv] = old[1][:nv]
        self.q_count[:nq] = old[2][:nq]
        self.q_value[:nq] = old[3][:nq]
        self.q_child[: nq * self.n_obs] = old[4][: nq * self.n_obs]

    def reroot(self, action: int, observation: int) -> bool:
        """Keep only the subtree below the root's (action, observation), its history node the new root.

        Returns False (and leaves the tree as it is) when that node is absent or not expanded.
        """
        if not self.root_expanded:
            return False
        q = int(self.v_first_q[ROOT]) + int(action)
        child = int(self.q_child[child_slot(q, self.n_obs, int(observation))])
        if child == NO_CHILD or self.v_first_q[child] == UNEXPANDED:
            return False
        old = self.arrays()[:5]
        spare = self._spare
        if spare is None or spare[0].shape[0] != old[0].shape[0]:
            self._alloc(old[0].shape[0])
        else:
            self.v_count, self.v_first_q, self.q_count, self.q_value, self.q_child = spare
        args = (child, self.n_actions, self.n_obs, *old, *self.arrays())
        if self._compact is None:  # the arrays' types never change: one entry point per tree (`planning.entry`)
            self._compact = entry_point(_compact, *args)
        self._compact(*args)
        self._spare = old
        return True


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
def _compact(root, n_actions, n_obs, v_count, v_first_q, q_count, q_value, q_child,
             nv_count, nv_first_q, nq_count, nq_value, nq_child, sizes):  # fmt: skip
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
