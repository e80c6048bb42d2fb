"""The active-search planner: POMCP over the POMP paper's POMDP, with its belief over the target.

Usage (the episode runner's loop)::

    planner = ActiveSearchPlanner(pose_graph, visibility, config, seed=0, start_pose=s0)
    planner.observe(detector_output_at_start)          # optional: the first frame
    while not done:
        a, stats = planner.plan()                       # index into config.actions
        next_pose = pose_graph.transitions(config.actions)[planner.pose, a]
        planner.update(a, next_pose, detector_output)   # 0/1

The planner never touches the dataset or the detector: the runner moves the agent and reports
the detector's output.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from common.errors import PompError
from mapping.posegraph import PoseGraph
from mapping.visibility import VisibilityCache
from planning.belief import CategoricalBelief, entropy
from planning.config import PlannerConfig
from planning.models.active_search import ActiveSearch
from planning.pomcp import POMCP
from planning.rng import make_rng, sample_categorical, spawn


class PlanningInputError(PompError, ValueError):
    """Inputs the planner cannot work with (a pose out of range, a bad prior or observation)."""


@dataclass(frozen=True)
class PlanStats:
    """Statistics of one planning step (for logging).

    Attributes:
        simulations: POMCP simulations run, count.
        seconds: wall-clock time of the step, seconds.
        value: estimated discounted return of the chosen action, reward units.
        n_tree_nodes: history nodes in the search tree after the step, count.
        reused_tree: whether the search started from the subtree kept after the last real step.
        action_values: V(root, a) per action (nan if never simulated), reward units.
        action_visits: N(root, a) per action, count.
        belief_entropy: entropy of the belief over the target cell at the root, nats.
    """

    simulations: int
    seconds: float
    value: float
    n_tree_nodes: int
    reused_tree: bool
    action_values: tuple[float, ...]
    action_visits: tuple[int, ...]
    belief_entropy: float


@dataclass(frozen=True)
class UpdateStats:
    """Statistics of one belief update.

    Attributes:
        seconds: wall-clock time of the update (belief and tree), seconds.
        recovered: the observation contradicted the whole belief under the detector model, and
            the belief was rebuilt (see `BeliefConfig.recovery_error_probability`).
        n_kept: particles kept by the rejection filter (particle belief; K for the exact one).
        n_reinvigorated: particles drawn afresh from the exact posterior (particle belief).
        belief_entropy: entropy of the belief after the update, nats.
    """

    seconds: float
    recovered: bool
    n_kept: int
    n_reinvigorated: int
    belief_entropy: float


class ActiveSearchPlanner:
    """POMCP planner for active visual search over a pose graph and a visibility cache.

    Args:
        pose_graph: the scene's poses and moves.
        visibility: which candidate cells each pose sees (its columns are the target's cells).
        config: planner configuration (actions, search, belief, rewards, detector model).
        seed: seed of every random draw (same seed and inputs, same actions).
        start_pose: the agent's pose at the start (visited from the start).
        prior: optional (K,) non-negative weights over candidate columns; uniform if None.
    """

    def __init__(
        self,
        pose_graph: PoseGraph,
        visibility: VisibilityCache,
        config: PlannerConfig = PlannerConfig(),
        seed: int = 0,
        start_pose: int = 0,
        prior: np.ndarray | None = None,
    ):
        if visibility.n_poses != pose_graph.n_poses:
            raise PlanningInputError(
                f"the visibility cache has {visibility.n_poses} poses but the pose graph {pose_graph.n_poses}"
            )
        if not 0 <= start_pose < pose_graph.n_poses:
            raise PlanningInputError(f"start pose {start_pose} is not a pose index (0..{pose_graph.n_poses - 1})")
        if visibility.n_candidates == 0:
            raise PlanningInputError("the visibility cache has no candidate cells: nothing to search for")
        if seed < 0:
            raise PlanningInputError(f"seed must be >= 0, got {seed}")
        self.config = config
        self.pose_graph = pose_graph
        self.visibility = visibility
        self.transitions = pose_graph.transitions(config.actions)
        self.model = ActiveSearch(
            self.transitions, visibility, config.rewards, config.detector, config.rollout_policy
        )
        root = make_rng(seed)
        self._rng_search = spawn(root)
        self._rng_belief = spawn(root)
        self.engine = POMCP(self.model, config.search, self._rng_search)
        det = config.detector
        try:
            self.exact = CategoricalBelief(
                prior, visibility, det.miss_probability, det.false_positive_probability,
                config.belief.recovery_error_probability,
            )  # fmt: skip
        except ValueError as exc:
            raise PlanningInputError(str(exc)) from None
        self.k = visibility.n_candidates
        self._pose = int(start_pose)
        self.model.visit(self._pose)
        self.particles = (
            sample_categorical(self.exact.probs, config.belief.n_particles, self._rng_belief)
            if config.belief.kind == "particles"
            else None
        )
        self._reused = False
        self.n_steps = 0

    @classmethod
    def from_bundle(cls, bundle, config: PlannerConfig = PlannerConfig(), seed: int = 0, start_pose: int = 0,
                    prior: np.ndarray | None = None) -> "ActiveSearchPlanner":  # fmt: skip
        """From a `mapping.bundle.MapBundle` (reads its `pose_graph` and `visibility`)."""
        return cls(bundle.pose_graph, bundle.visibility, config, seed, start_pose, prior)

    # -- state ----------------------------------------------------------------------------------
    @property
    def pose(self) -> int:
        """The agent's current pose index."""
        return self._pose

    @property
    def visited(self) -> np.ndarray:
        """bool (N,) poses visited in this run (a copy)."""
        return self.model.real_visited.astype(bool)

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.config.actions

    def belief(self) -> np.ndarray:
        """float64 (K,) probability of the target in each candidate column.

        The exact posterior, or for the particle belief the particles' histogram.
        """
        if self.particles is None:
            return self.exact.probs.copy()
        return np.bincount(self.particles, minlength=self.k) / self.particles.shape[0]

    def belief_entropy(self) -> float:
        """Entropy of `belief()`, nats."""
        return entropy(self.belief())

    # -- planning -------------------------------------------------------------------------------
    def plan(self) -> tuple[int, PlanStats]:
        """Search from the current belief; returns (action index into config.actions, stats)."""
        t0 = time.perf_counter()
        if self.particles is not None:
            result = self.engine.search(self.model.states(self._pose, self.particles))
        else:
            support = np.flatnonzero(self.exact.probs)
            result = self.engine.search(self.model.states(self._pose, support), self.exact.probs[support])
        stats = PlanStats(
            simulations=result.simulations,
            seconds=time.perf_counter() - t0,
            value=result.value,
            n_tree_nodes=result.n_tree_nodes,
            reused_tree=self._reused,
            action_values=tuple(float(v) for v in result.action_values),
            action_visits=tuple(int(v) for v in result.action_visits),
            belief_entropy=self.belief_entropy(),
        )
        return result.action, stats

    def update(self, action_index: int, next_pose: int, observation: int, condition: bool = True) -> UpdateStats:
        """The real step: `action_index` was executed, the agent is at `next_pose`, the detector said `observation`.

        `next_pose` is normally ``transitions[pose, action]``; if the runner reports another pose
        the planner follows it (and drops the search tree, whose histories assumed the model's).
        `condition` False moves the agent and the tree without conditioning the belief: a frame seen
        before adds nothing (AVD's frames are fixed; under a detector model with error rates, the
        same frame counted twice would be two independent draws).
        """
        t0 = time.perf_counter()
        if not 0 <= action_index < len(self.config.actions):
            raise PlanningInputError(f"action index {action_index} is not one of 0..{len(self.config.actions) - 1}")
        self._check_pose(next_pose)
        observation = self._check_observation(observation)
        expected = int(self.transitions[self._pose, action_index])
        if next_pose == expected:
            self._reused = self.engine.advance(action_index, observation)
        else:
            self.engine.reset()
            self._reused = False
        self._pose = int(next_pose)
        self.model.visit(self._pose)
        self.n_steps += 1
        if not condition:
            return UpdateStats(time.perf_counter() - t0, False, self.k, 0, self.belief_entropy())
        return self._condition(observation, t0)

    def observe(self, observation: int) -> UpdateStats:
        """An observation at the current pose without a move (e.g. the first frame); drops the tree."""
        t0 = time.perf_counter()
        observation = self._check_observation(observation)
        self.engine.reset()
        self._reused = False
        return self._condition(observation, t0)

    def _condition(self, observation: int, t0: float) -> UpdateStats:
        recovered = self.exact.update(self._pose, observation)
        n_kept, n_reinv = self.k, 0
        if self.particles is not None:
            cfg = self.config.belief
            n = cfg.n_particles
            # Thin (fewer than n kept): the rest drawn afresh from the exact posterior (which knows
            # the whole history, unlike a local perturbation of the survivors), in the same call.
            out, n_kept = self.model.filter_targets(
                self.particles, self._pose, observation, n, cfg.rejection_tries_per_particle * n, self._rng_belief,
                refill=self.exact.probs,
            )  # fmt: skip
            if n_kept == 0:
                recovered = True
            n_reinv = n - n_kept
            self.particles = out
        if recovered:
            self.engine.reset()  # the tree's histories were built under the contradicted model
            self._reused = False
        return UpdateStats(
            seconds=time.perf_counter() - t0,
            recovered=recovered,
            n_kept=int(n_kept),
            n_reinvigorated=int(n_reinv),
            belief_entropy=self.belief_entropy(),
        )

    def _check_pose(self, pose: int) -> None:
        if not 0 <= pose < self.pose_graph.n_poses:
            raise PlanningInputError(f"pose {pose} is not a pose index (0..{self.pose_graph.n_poses - 1})")

    @staticmethod
    def _check_observation(observation: int) -> int:
        if observation not in (0, 1):
            raise PlanningInputError(f"observation must be 0 or 1, got {observation!r}")
        return int(observation)
