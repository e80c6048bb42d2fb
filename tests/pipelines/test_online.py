"""``pomp-online`` (search without a prior map): the growing belief's rule, the policy on the tiny
synthetic scene (determinism, belief shape and mass, the known cells growing, success), and the
per-step planner on the known subgraph."""

from __future__ import annotations

import numpy as np

from mapping.grid import Label
from pipelines.episode.context import EpisodeContext
from pipelines.methods.pomp_online import OnlineSearchThenDock
from pipelines.episode.runner import play_episode
from pipelines.episode.spec import EpisodeSpec
from planning.config import PlannerConfig
from planning.growing_belief import GrowingBelief, _columns, revive_mass
from tests.avd_fixtures import starts_by_name


def test_growing_belief_rule():
    """Mass sums to one; a cell revealed empty gets none and its mass spreads in proportion; a
    detection keeps only the seen cells; a contradiction restarts on the unseen hypotheses."""
    b = GrowingBelief(6)
    b.probs = np.array([0.1, 0.2, 0.3, 0.1, 0.2, 0.1])
    hyp = np.array([True, True, False, True, True, True])  # cell 2 revealed EMPTY
    b.update(hyp, np.array([0], dtype=np.int64), 0)  # cell 0 seen, no detection
    assert np.isclose(b.probs.sum(), 1.0)
    assert b.probs[2] == 0 and b.probs[0] == 0
    rest = np.array([0.2, 0.1, 0.2, 0.1])
    assert np.allclose(b.probs[[1, 3, 4, 5]], rest / rest.sum())  # proportional
    b.update(hyp, np.array([3, 4], dtype=np.int64), 1)  # the target is seen: only seen cells remain
    assert np.flatnonzero(b.probs).tolist() == [3, 4] and np.isclose(b.probs.sum(), 1.0)
    assert b.update(hyp, np.array([1], dtype=np.int64), 1)  # impossible under the deterministic model
    assert np.isclose(b.probs.sum(), 1.0) and b.probs[1] == 0


def _columns_numpy(views: list[np.ndarray], probs: np.ndarray):
    """`plan_known`'s columns as numpy formed them before `_columns` (the reference)."""
    lengths = np.array([r.size for r in views], dtype=np.int64)
    flat = np.concatenate(views) if views else np.zeros(0, dtype=np.int64)
    cells = np.sort(flat)
    cells = cells[np.concatenate(([True], cells[1:] != cells[:-1]))] if cells.size else cells
    cells = cells[probs[cells] > 0]
    j = np.searchsorted(cells, flat)
    ok = (j < cells.size) & (cells[np.minimum(j, max(cells.size - 1, 0))] == flat) if cells.size else np.zeros(flat.size, dtype=bool)
    row_of = np.repeat(np.arange(len(views)), lengths)
    indptr = np.zeros(len(views) + 1, dtype=np.int64)
    np.cumsum(np.bincount(row_of[ok], minlength=len(views)), out=indptr[1:])
    return cells, indptr, j[ok].astype(np.int32)


def test_columns_are_the_numpy_columns():
    """The planner's columns (cells some view holds that have mass) and each view's CSR row, on
    random views (empty ones included) and beliefs with zero-mass cells."""
    rng = np.random.default_rng(0)
    for _ in range(500):
        n = int(rng.integers(1, 200))
        probs = rng.random(n) * (rng.random(n) < 0.6)
        views = [np.unique(rng.integers(0, n, size=int(rng.integers(0, 25)))).astype(np.int64) for _ in range(int(rng.integers(0, 12)))]
        lengths = np.array([v.size for v in views], dtype=np.int64)
        flat = np.concatenate(views) if views else np.zeros(0, dtype=np.int64)
        for got, want in zip(_columns(flat, lengths, probs), _columns_numpy(views, probs)):
            assert got.dtype == want.dtype and np.array_equal(got, want)


def test_revive_when_known_poses_see_no_mass():
    """Once every cell the known poses see holds (almost) no mass, the belief restarts uniform over
    the hypothesis cells among them; while some mass is left there, nothing changes."""
    b = GrowingBelief(6)
    b.probs = np.array([0.0, 0.0, 0.0, 0.5, 0.5, 0.0])  # the mass sits where no known pose looks
    hyp = np.array([True, False, True, True, True, True])  # cell 1 known EMPTY
    visible = np.array([True, True, True, False, False, False])
    assert b.revive(visible, hyp, 1e-6) and b.recovered
    assert np.allclose(b.probs, [0.5, 0.0, 0.5, 0.0, 0.0, 0.0])
    before = b.probs.copy()
    assert not b.revive(visible, hyp, 1e-6) and np.array_equal(b.probs, before)
    assert not b.revive(np.arange(6) == 1, hyp, 1e-6)  # no hypothesis cell in view: nothing to restart on
    b.probs = np.array([0.01, 0.0, 0.01, 0.49, 0.49, 0.0])  # 2 % in view: below the paper's threshold
    assert revive_mass(PlannerConfig()) == 0.05
    assert b.revive(visible, hyp, revive_mass(PlannerConfig())) and np.allclose(b.probs[[0, 2]], 0.5)


def _spec(tiny_scene, tiny_bundle, i=0, seed=0):
    target, starts = sorted(starts_by_name(tiny_scene).items())[i]
    return EpisodeSpec(str(tiny_bundle), target, starts[0], "pomp-online", "gt", 60, seed)


def test_policy_map_grows_and_belief_is_a_distribution(tiny_scene, tiny_bundle):
    ctx = EpisodeContext.load(_spec(tiny_scene, tiny_bundle))
    pol = OnlineSearchThenDock(ctx)
    image = ctx.image_of(ctx.start)
    pol.perceive(0, ctx.start, image, ctx.detector.detect(image, ctx.target_ids))
    # the start frame only: the rest of the grid is still unknown
    assert 0 < pol.n_known_cells < ctx.bundle.grid.spec.n_cells
    assert pol.belief().shape == (ctx.bundle.visibility.n_candidates,)
    assert np.isclose(pol.growing.probs.sum(), 1.0)
    known = pol.map.labels.ravel()
    revealed_free = np.flatnonzero((known == Label.EMPTY) | (known == Label.OCCLUSION))
    assert revealed_free.size and (pol.growing.probs[revealed_free] == 0).all()
    # the agent's map agrees with the world wherever it knows a label
    truth = ctx.bundle.grid.labels.ravel()
    assert np.array_equal(known[known != Label.UNKNOWN], truth[known != Label.UNKNOWN])


def test_episode_deterministic_and_known_cells_grow(tiny_scene, tiny_bundle):
    spec = _spec(tiny_scene, tiny_bundle, seed=3)
    a, b = play_episode(spec), play_episode(spec)
    strip = lambda ep: [{k: v for k, v in s.__dict__.items() if k != "planning_seconds"} for s in ep.steps]  # noqa: E731
    assert strip(a) == strip(b)
    counts = [s.known_cells for s in a.steps]
    assert all(c is not None for c in counts) and counts == sorted(counts) and counts[-1] > counts[0]


def test_online_succeeds_on_the_tiny_scene(tiny_scene, tiny_bundle):
    """Every target from 2 AVDB starts: the online search finds and docks most of the time."""
    results = []
    for target, starts in sorted(starts_by_name(tiny_scene).items()):
        for start in starts[:2]:
            results.append(play_episode(EpisodeSpec(str(tiny_bundle), target, start, "pomp-online", "gt", 60, 0)).result)
    sr = np.mean([r.metrics.success for r in results])
    assert sr >= 0.5, sr
    assert all(r.metrics.detected_at_step >= 0 for r in results if r.metrics.success)


def test_sliced_depth_frames_drive_the_episode(tiny_scene, tiny_bundle, monkeypatch):
    """With `slice_frames` on, the map comes from the depth frames sliced by the z-band (the ray
    sensor is never asked), grows, and the episode stays deterministic."""
    from mapping.online_map import OnlineMap

    monkeypatch.setattr(OnlineSearchThenDock, "slice_frames", True)

    def no_ray_sensor(self, pose):
        raise AssertionError("the ray sensor was used with depth frames")

    monkeypatch.setattr(OnlineMap, "_ray_sensor", no_ray_sensor)
    spec = _spec(tiny_scene, tiny_bundle, seed=1)
    a, b = play_episode(spec), play_episode(spec)
    counts = [s.known_cells for s in a.steps]
    assert counts[-1] > counts[0] and [s.pose for s in a.steps] == [s.pose for s in b.steps]


def _first_detection(ctx):
    """(pose, image, detections) of the first pose, in index order, whose frame detects the target."""
    for pose in range(ctx.bundle.pose_graph.n_poses):
        image = ctx.image_of(pose)
        dets = ctx.detector.detect(image, ctx.target_ids)
        if dets:
            return pose, image, dets
    raise AssertionError("no frame shows the target")


def test_a_frame_seen_again_is_not_localised_again(tiny_scene, tiny_bundle):
    """AVD's frames are fixed: the second time a frame comes, its detection neither re-localises
    the target nor touches the docking plan."""
    ctx = EpisodeContext.load(_spec(tiny_scene, tiny_bundle))
    pol = OnlineSearchThenDock(ctx)
    pose, image, dets = _first_detection(ctx)
    assert pol.perceive(1, pose, image, dets) is not None
    plan = pol.docker.plan
    assert pol.perceive(2, pose, image, dets) is None
    assert pol.docker.plan is plan and len(pol.docker.history) == 1


def test_a_destination_that_does_not_show_the_target_gives_way(tiny_scene, tiny_bundle):
    """Reaching a destination whose frame has no detection does not end the episode: docking
    re-plans to a destination not tried yet, until `DESTINATION_TRIES` destinations were reached."""
    from pipelines.methods import pomp_online as online

    ctx = EpisodeContext.load(_spec(tiny_scene, tiny_bundle))
    pol = OnlineSearchThenDock(ctx)
    pose, image, dets = _first_detection(ctx)
    pol.perceive(1, pose, image, dets)
    reached = []
    for step in range(2, 40):
        dest = pol.docker.destination
        pol.approach.goal = None
        pol.after_move(0, dest, lambda: 0)  # stand on the destination (its frame joins the map)
        pol.perceive(step, dest, ctx.image_of(dest), [])  # and pretend it shows nothing
        decision = pol.decide(dest, at_end=False)
        if decision.action is None:
            break
        reached.append(dest)
        assert pol.docker.destination not in pol._tried
    assert decision.action is None
    assert len(pol._tried) == online.DESTINATION_TRIES - 1 and set(pol._tried) <= set(reached)


def _docked(ctx):
    """(the policy after the first detection, told that its frame shows the target; the plan's
    destination): the policy as it stands on a destination that shows the target."""
    pol = OnlineSearchThenDock(ctx)
    pose, image, dets = _first_detection(ctx)
    pol.perceive(1, pose, image, dets)
    dest = pol.docker.destination
    pol._sees_target = True  # the destination's frame shows the target
    return pol, dest


class _StubDocker:
    def __init__(self, destination, n_steps):
        from types import SimpleNamespace

        self.plan = SimpleNamespace(destination=destination, steps=((0, destination),) * n_steps)


def test_a_new_plan_from_a_view_of_the_target_must_be_worth_its_moves(tiny_scene, tiny_bundle, monkeypatch):
    """At a destination that shows the target, the estimate from depth (`_arrived`), a re-plan is
    kept only for another view of the same spot or a destination nearer by `APPROACH_GAIN_M` +
    `NEAR_GAIN_PER_MOVE_M` a move (`docking.approach`)."""
    from docking import approach as online

    ctx = EpisodeContext.load(_spec(tiny_scene, tiny_bundle))
    pol, dest = _docked(ctx)
    g = ctx.bundle.pose_graph
    assert pol._arrived(dest) and not pol._arrived(0 if dest else 1)  # only the destination is arrived at
    pol._estimate_from_depth = False
    assert not pol._arrived(dest)  # a box-height guess keeps re-planning
    pol._estimate_from_depth = True
    # an estimate 2 m ahead of the destination, on its optical axis (so it still faces it)
    h = g.heading_rad[dest]
    pol._estimate = np.r_[g.position_xy_m[dest] + 2.0 * np.array([np.cos(h), np.sin(h)]), pol._estimate[2]]
    dist = np.hypot(*(g.position_xy_m - pol._estimate[None, :2]).T)
    other = np.flatnonzero((g.position_id != g.position_id[dest]) & (dist < 1.85) & (dist > 0.8))
    assert other.size
    far = int(other[0])
    same_spot = int(np.flatnonzero((g.position_id == g.position_id[dest]) & (np.arange(g.n_poses) != dest))[0])
    old = pol._docker
    for new, n_steps, kept in ((far, 40, False), (far, 1, True), (same_spot, 3, True)):
        stub = _StubDocker(new, n_steps)
        monkeypatch.setattr(pol, "_redock", lambda pose, stub=stub: setattr(pol, "_docker", stub))
        pol._docker = old
        pol._redock_if_worth(dest)
        assert (pol._docker is stub) == kept, (new, n_steps)
    # the price of the 40 moves is what rejects the far destination
    assert dist[dest] - dist[far] < online.APPROACH_GAIN_M + 40 * online.NEAR_GAIN_PER_MOVE_M
