"""Configuration of the planner: frozen dataclasses, every field documented with its unit.

Load with ``common.config.load_config(PlannerConfig, file, overrides)``; dotted keys address the
nested tables (``search.n_simulations=2048``, ``detector.miss_probability=0.2``). Defaults follow
the POMP authors' code: +1000 for seeing the target, -1 per step, -10 for a revisit, gamma 0.97,
1024 simulations, 1024 particles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from mapping.posegraph import ACTION_NAMES, POMP_ACTIONS


#: Bounds that keep a planning step within memory and time a machine has (a step keeps one tree
#: node per simulation, ~150 bytes each, and the particle belief 8 bytes per particle). A
#: simulation's depth (`SearchConfig.horizon`) sizes the search's path buffers, 24 bytes per depth
#: step (2.4 MB at `MAX_DEPTH`), and every simulation may roll out that deep, one simulated move
#: per step: at `MAX_DEPTH` x 1024 simulations a planning step already makes 10^8 moves, so a
#: deeper horizon buys nothing but time (and a horizon of 10^12, as gamma -> 1 with a tiny
#: epsilon implies, would ask for terabytes). A planning step's time budget beyond a minute would
#: make an episode of 100 moves take hours.
MAX_SIMULATIONS = 1_000_000
MAX_TIME_BUDGET_S = 60.0
MAX_DEPTH = 100_000
MAX_PARTICLES = 10_000_000
#: Largest reward magnitude: the search sums discounted rewards over up to `MAX_DEPTH` steps in
#: float64, and UCB1's constant is their range, so rewards stay far from overflow.
MAX_REWARD = 1e12


@dataclass(frozen=True)
class SearchConfig:
    """POMCP search parameters (shared by every model)."""

    n_simulations: int = 1024
    """Simulations per planning step (used when `time_budget_s` is unset), count, at most
    `MAX_SIMULATIONS` (each simulation adds a tree node of ~150 bytes that the step keeps)."""
    time_budget_s: float | None = None
    """If set, search for this long per planning step instead of `n_simulations`, seconds, at most
    `MAX_TIME_BUDGET_S`."""
    gamma: float = 0.97
    """Discount factor per step, unitless in (0, 1]."""
    epsilon: float = 0.01
    """Simulations (tree and rollout) stop at the first depth d with gamma^d < epsilon, unitless;
    without `max_depth`, that depth (about log(epsilon) / log(gamma)) must be at most `MAX_DEPTH`."""
    max_depth: int | None = None
    """Optional cap on that depth, steps (None: only epsilon bounds it)."""
    exploration_constant: float | None = None
    """UCB1 constant c, reward units; None: the model's reward range (max - min one-step reward)."""
    reuse_tree: bool = True
    """After the real action and observation, keep the matching subtree for the next search."""

    def __post_init__(self) -> None:
        if not 1 <= self.n_simulations <= MAX_SIMULATIONS:
            raise ValueError(f"n_simulations must be in [1, {MAX_SIMULATIONS}], got {self.n_simulations}")
        if self.time_budget_s is not None and not 0 < self.time_budget_s <= MAX_TIME_BUDGET_S:
            raise ValueError(f"time_budget_s must be in (0, {MAX_TIME_BUDGET_S:g}] seconds, got {self.time_budget_s}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.epsilon < 1:
            raise ValueError(f"epsilon must be in (0, 1), got {self.epsilon}")
        if self.gamma == 1 and self.max_depth is None:
            raise ValueError("gamma = 1 needs max_depth (epsilon alone never stops a simulation)")
        if self.max_depth is None and 0 < self.gamma < 1 and 0 < self.epsilon < 1 and math.log(self.epsilon) / math.log(self.gamma) > MAX_DEPTH:
            depth = math.log(self.epsilon) / math.log(self.gamma)
            raise ValueError(f"gamma={self.gamma!r} with epsilon={self.epsilon!r} implies simulations {depth:.3g} steps deep "
                             f"(log(epsilon)/log(gamma)), more than {MAX_DEPTH} (each step holds 24 bytes of search path and costs a "
                             "simulated move): raise epsilon, lower gamma or set max_depth")
        if self.max_depth is not None and not 1 <= self.max_depth <= MAX_DEPTH:
            raise ValueError(f"max_depth must be in [1, {MAX_DEPTH}], got {self.max_depth}")
        if self.exploration_constant is not None and not (math.isfinite(self.exploration_constant) and self.exploration_constant >= 0):
            raise ValueError(f"exploration_constant must be finite and >= 0, got {self.exploration_constant}")
        if self.exploration_constant is not None and self.exploration_constant < 0:
            raise ValueError(f"exploration_constant must be >= 0, got {self.exploration_constant}")


@dataclass(frozen=True)
class RewardConfig:
    """Rewards of the active-search POMDP, reward units per step."""

    found_reward: float = 1000.0
    """Reward of a move after which the target is seen (and detected); ends the episode."""
    step_reward: float = -1.0
    """Reward of a move to a pose not visited before in this run."""
    revisit_reward: float = -10.0
    """Reward of a move to a pose already visited in this run (replaces `step_reward`); a blocked
    move stays in place, so it is a revisit too."""

    def __post_init__(self) -> None:
        for name in ("found_reward", "step_reward", "revisit_reward"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > MAX_REWARD:
                raise ValueError(f"{name} must be a finite number of magnitude at most {MAX_REWARD:g}, got {v!r}")


@dataclass(frozen=True)
class DetectorModelConfig:
    """The planner's model of the object detector, P(observation | target seen or not).

    Both at 0: the paper's deterministic model (observation 1 exactly when the pose sees the
    target cell). Simulations draw observations from this model too, and a simulated episode ends
    (with `found_reward`) when the target is seen and detected.
    """

    miss_probability: float = 0.0
    """P(observation 0 | the pose sees the target), probability."""
    false_positive_probability: float = 0.0
    """P(observation 1 | the pose does not see the target), probability."""

    def __post_init__(self) -> None:
        for name in ("miss_probability", "false_positive_probability"):
            p = getattr(self, name)
            if not 0 <= p < 1:
                raise ValueError(f"{name} must be in [0, 1), got {p}")
        if self.miss_probability + self.false_positive_probability >= 1:
            raise ValueError("miss_probability + false_positive_probability must be < 1 (else detections carry no information)")


@dataclass(frozen=True)
class BeliefConfig:
    """The belief over the target's candidate cell."""

    kind: Literal["particles", "exact"] = "particles"
    """``particles``: POMCP's unweighted particle filter (the paper's); ``exact``: the categorical
    posterior over candidate cells, the root state drawn from it."""
    n_particles: int = 1024
    """Particles of the particle belief, count."""
    rejection_tries_per_particle: int = 8
    """The particle filter draws at most this many candidates per particle before it counts the
    belief as thin and reinvigorates it (from the exact posterior), count."""
    recovery_error_probability: float = 0.1
    """When an observation contradicts the whole belief (probability zero under the detector
    model, e.g. a false detection with a deterministic model), the posterior is recomputed from
    the prior over the whole history with both detector error rates at least this, probability."""

    def __post_init__(self) -> None:
        if not 1 <= self.n_particles <= MAX_PARTICLES:
            raise ValueError(f"n_particles must be in [1, {MAX_PARTICLES}], got {self.n_particles}")
        if self.rejection_tries_per_particle < 1:
            raise ValueError(f"rejection_tries_per_particle must be >= 1, got {self.rejection_tries_per_particle}")
        if not 0 < self.recovery_error_probability < 0.5:
            raise ValueError(f"recovery_error_probability must be in (0, 0.5), got {self.recovery_error_probability}")


@dataclass(frozen=True)
class PlannerConfig:
    """The active-search planner (POMP paper section 3.1)."""

    actions: tuple[str, ...] = POMP_ACTIONS
    """Moves the planner may choose, names from `mapping.posegraph.ACTION_NAMES`."""
    rollout_policy: Literal["random", "unvisited"] = "random"
    """``random``: uniform over `actions` (the paper's); ``unvisited``: uniform over the moves to
    poses not yet visited in this run (uniform over all if none)."""
    search: SearchConfig = field(default_factory=SearchConfig)
    """POMCP parameters."""
    belief: BeliefConfig = field(default_factory=BeliefConfig)
    """Belief representation."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Rewards of the POMDP."""
    detector: DetectorModelConfig = field(default_factory=DetectorModelConfig)
    """Detector model of the belief update and the simulations; with ``evidence.enabled`` (the
    default) an episode replaces it by its detector's own model (`pipelines.evidence`)."""

    def __post_init__(self) -> None:
        if not self.actions:
            raise ValueError("actions must not be empty")
        unknown = [a for a in self.actions if a not in ACTION_NAMES]
        if unknown:
            raise ValueError(f"unknown actions {unknown}; valid: {list(ACTION_NAMES)}")
        if len(set(self.actions)) != len(self.actions):
            raise ValueError(f"actions repeat: {list(self.actions)}")
