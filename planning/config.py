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
class VerificationConfig:
    """When a detection ends the search: the rule that survives false positives (``verification.*``).

    With `enabled`, a detection is evidence, not a commitment. Each localised detection backs the
    target hypothesis it agrees with (`planning.hypotheses`) or opens one. A hypothesis'
    *support* is the number of distinct poses whose detections agree with it, its *unseen* count
    the distinct poses that should have shown it (the visibility cache sees its cell, it projects
    inside the middle of the image, in range) but did not. It is *live* while ``unseen <
    unseen_per_view * support`` (`lone_unseen_per_view` while it is the only hypothesis,
    `triangulated_unseen_per_view` once its support spans two positions), and *confirmed* when
    live with ``support >= confirm_views``. The agent docks toward the best live hypothesis
    (confirmed first, then most support, then most recently seen) and replans as its estimate
    improves; if it stops being live, the search resumes (docking toward the only hypothesis goes
    on to its destination: `lone_docks_to_destination`). At the destination the agent stops if the
    hypothesis is confirmed and in view (or `stop_views`, `lone_stop_positions`); otherwise the
    hypothesis waits for one more agreeing view before docking may head for it again, and if the
    frame did not show it, its detections are retracted from the planner's belief and its cells
    lowered by `lower_factor`; the search resumes within the move budget. Near the end of the
    budget, a last guess: see `last_guess_margin_moves`.
    """

    enabled: bool = True
    """False: the POMP paper's rule, the first localised detection ends the search and docking
    stops at its destination whatever it sees there."""
    agree_radius_m: float = 1.0
    """A detection localised from depth agrees with a hypothesis when its point lies within this
    x-y distance of the hypothesis' estimate, metres."""
    bearing_agree_radius_m: float = 0.5
    """A detection without depth agrees when its bearing-and-size point, or its bearing ray, passes
    within this x-y distance of the hypothesis' estimate, metres (tighter: a ray reaches far)."""
    confirm_views: int = 2
    """Distinct poses whose detections must agree before a hypothesis is confirmed, count."""
    unseen_per_view: float = 2.0
    """A hypothesis stays live while its unseen count is below this many times its support, unitless."""
    lone_unseen_per_view: float = 4.0
    """The same while it is the episode's only hypothesis (nothing else to pursue; no false
    positive seen yet), unitless."""
    triangulated_unseen_per_view: float = 8.0
    """The same (when larger than the two above) once its support spans two positions (AVD's 12
    headings of one spot are one position, `mapping.posegraph.PoseGraph.position_id`), unitless. A
    silent view is then weak evidence: false detections agreeing from two places are a rarer
    coincidence than missed detections of a real target, while a hypothesis that rests on one
    place stays easy to drop (on Home_001_2's metadata at 80 % misses the only hypothesis, seen
    from two places, was dropped a move or two short of its destination)."""
    stop_views: int = 3
    """A confirmed hypothesis with this many views stops the agent at its destination even when
    that frame does not show it (a miss is then likelier than a coincidence), count."""
    lone_stop_positions: int | None = 2
    """The same for a confirmed hypothesis whose support spans this many positions while it is the
    episode's only one and no frame can contradict it (not checkable, see
    `other_objects_contradict`, whose silent-destination rule serves the checkable ones), unless
    the destination frame shows another object whose box spans the hypothesis' image column (the
    detector's `detect_others`): no false detection seen in the episode, and agreeing views from
    different places, make a silent destination frame a likelier miss than a coincidence; but a
    false detection is another object taken for the target, and that object then stands where
    the hypothesis lies. Count; None: never, only `stop_views`. On Home_001_2's metadata (avdb,
    580 episodes per ratio) APL at 80 % misses 37.2 -> 34.2 moves (the paper's rule: 31.2), at
    60 % 25.7 -> 25.2; without the other-object test, 32.6 at 80 % but SR at 40 % false
    positives under EAT 0.84 -> 0.81 (0.89x the noise-free 0.91, below the 0.9x goal), with it
    0.84 (0.92x)."""
    lone_docks_to_destination: bool = True
    """Docking toward the episode's only hypothesis, one no frame can contradict, goes on to its
    destination when silent views on the way stop it being live, and the destination decides
    (stop, a second look, or hold and lower): there is nothing else to pursue, and the frames of
    the approach are the likeliest to add views. False: docking turns back as soon as it is not live."""
    destination_tries: int = 2
    """Destinations tried for a hypothesis (each a different pose) before it waits for a new view, count."""
    look_again_max_moves: int | None = 4
    """A further destination is tried only if it is at most this many moves away (a second look
    from across the room costs more than it tells: the search resumes instead), moves; None: any."""
    view_margin: float = 0.15
    """A point counts as in view only when it projects at least this fraction of the image width
    inside either edge, fraction of the width in [0, 0.5)."""
    lower_factor: float = 0.1
    """A hypothesis not in view at its destination has the belief at its candidate cells (within
    `agree_radius_m` of its estimate) multiplied by this, unitless in (0, 1]."""
    last_guess_margin_moves: int | None = 2
    """When the moves left are no more than the docking path to the best-supported hypothesis
    (live or not) plus this many, the agent docks there and stops whatever it sees: a guess beats
    running out of moves, moves; None: never (the search may end at the budget)."""
    last_guess_any_destination: bool = True
    """The last guess at a hypothesis no frame can contradict (not checkable) may dock to a
    destination already tried for it: it stops whatever is in view, the destinations tried first
    are the best for the estimate, and where detections are missed their silent frames say little
    (on Home_001_2's metadata at 80 % misses, guesses sent elsewhere failed the success rule);
    False, or a checkable hypothesis (its silent destinations already stop the agent, see
    `other_objects_contradict`): only to untried ones."""
    guess_unexplored_fraction: float | None = 0.05
    """The last guess comes early once the search has nothing left to pursue: no hypothesis is
    eligible and the frames so far have seen all candidate cells but this fraction of them (the
    cells near the best-supported hypothesis not counted; `mapping.visibility`'s "seen"). A target
    seen rarely (many missed detections) is then the best remaining explanation, and searching on
    only lengthens the path; fraction of the candidate cells in [0, 1); None: only near the end."""
    other_objects_contradict: bool = True
    """A frame that should show a hypothesis and instead shows another object there (a box of
    another instance that covers the hypothesis' projection and localises within the agree radius;
    the detector's `detect_others`) *contradicts* it: a false positive is another object taken for
    the target, and other views of that object name it. A contradicted hypothesis is live only
    while its support exceeds its contradicting views; and a hypothesis never contradicted whose
    destination and nearby second look (`destination_tries`, `look_again_max_moves`) are both silent
    there (no box of the target, none of another object) stops the agent at the second, as the
    paper's rule stops at the first: with nothing else at that place, a missed detection is the
    likelier explanation. Only where both are localised from depth (a bearing-only point is a
    guess: on Home_001_2's metadata, neighbours on a shelf contradicted true hypotheses and SR at
    40 % false positives fell from 0.45 to 0.41); elsewhere the `unseen_per_view` rule. False:
    contradictions are not looked for (detectors without `detect_others` give none either)."""
    fuse_depth: bool = True
    """A hypothesis' estimate fuses its depth readings (range-weighted, a gross miss gated out:
    `docking.localiser.TargetLocaliser`'s ``fuse_depth``), and docking re-picks its destination at
    every reading, keeping the plan's unless the pick qualifies better or is much closer
    (`docking.docker.Docker.on_detection`). One far reading's height is 3-5 cm off (pose tilt,
    Kinect noise), which moves a floor object's closest in-view pose by a position; its x-y 0.1 m
    off is a heading step near the target. On the synthetic presets (every AVDB start, ideal /
    Kinect-like sensors) POMP's SR goes from 1.00 / 0.93 (easy), 0.93 / 0.94 (medium), 0.95 / 0.97
    (hard) to 1.00 / 0.98, 0.91 / 0.94, 1.00 / 1.00. False: each hypothesis keeps its latest
    reading, re-planned when it moved `docking.replan_min_shift_m`."""

    def __post_init__(self) -> None:
        for name in ("agree_radius_m", "bearing_agree_radius_m", "unseen_per_view", "lone_unseen_per_view", "triangulated_unseen_per_view"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        for name in ("confirm_views", "stop_views", "destination_tries"):
            if not 1 <= getattr(self, name) <= 100:
                raise ValueError(f"{name} must be in [1, 100], got {getattr(self, name)}")
        if self.lone_stop_positions is not None and not 1 <= self.lone_stop_positions <= 100:
            raise ValueError(f"lone_stop_positions must be in [1, 100] or None, got {self.lone_stop_positions}")
        if self.look_again_max_moves is not None and not 1 <= self.look_again_max_moves <= 10_000:
            raise ValueError(f"look_again_max_moves must be in [1, 10000] or None, got {self.look_again_max_moves}")
        if self.guess_unexplored_fraction is not None and not 0 <= self.guess_unexplored_fraction < 1:
            raise ValueError(f"guess_unexplored_fraction must be in [0, 1) or None, got {self.guess_unexplored_fraction}")
        if not 0 <= self.view_margin < 0.5:
            raise ValueError(f"view_margin must be in [0, 0.5), got {self.view_margin}")
        if not 0 < self.lower_factor <= 1:
            raise ValueError(f"lower_factor must be in (0, 1], got {self.lower_factor}")
        if self.last_guess_margin_moves is not None and not 0 <= self.last_guess_margin_moves <= 1000:
            raise ValueError(f"last_guess_margin_moves must be in [0, 1000] or None, got {self.last_guess_margin_moves}")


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
    """Detector model of the belief update and the simulations."""
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    """When a detection ends the search (read by the episode's policy, not by POMCP)."""

    def __post_init__(self) -> None:
        if not self.actions:
            raise ValueError("actions must not be empty")
        unknown = [a for a in self.actions if a not in ACTION_NAMES]
        if unknown:
            raise ValueError(f"unknown actions {unknown}; valid: {list(ACTION_NAMES)}")
        if len(set(self.actions)) != len(self.actions):
            raise ValueError(f"actions repeat: {list(self.actions)}")
