"""The active-search POMDP, its beliefs and the planner."""

import numpy as np
import pytest
from numba import njit

from common.errors import PompError
from mapping.posegraph import POMP_ACTIONS
from mapping.visibility import VisibilityCache
from planning.belief import CategoricalBelief, entropy
from planning.config import BeliefConfig, DetectorModelConfig, PlannerConfig, RewardConfig, SearchConfig
from planning.models.active_search import ActiveSearch, sees
from planning.models.base import env_step
from planning.planner import ActiveSearchPlanner, PlanningInputError
from planning.rawptr import address
from planning.rng import make_rng

FWD, BWD, CW, CCW = (POMP_ACTIONS.index(a) for a in POMP_ACTIONS)


@njit
def _one_simulation(params, s, actions, rng):
    """Steps `actions` within ONE simulation (the visited stamps persist across its steps)."""
    params.begin_simulation()
    out = []
    for a in actions:
        s, o, r, t = params.step(s, a, rng)
        out.append((s, o, r, t))
    return out


def model(corridor, **kw):
    graph, vis = corridor
    return ActiveSearch.from_pose_graph(graph, vis, POMP_ACTIONS, **kw)


# -- the model ---------------------------------------------------------------------------------


def test_step_rewards_termination_and_blocked_moves(corridor):
    m, rng = model(corridor), make_rng(0)
    m.visit(0)
    s = m.state(0, 0)  # target in cell 0, seen only from pose 2
    s1, o, r, t = env_step(m, s, FWD, rng)
    assert (s1, o, r, t) == (m.state(1, 0), 0, -1.0, False)
    s2, o, r, t = env_step(m, s1, FWD, rng)
    assert (s2, o, r, t) == (m.state(2, 0), 1, 1000.0, True)
    assert env_step(m, s1, BWD, rng)[2] == -10.0  # back to the (really visited) start
    assert env_step(m, s, CW, rng)[0] == s  # blocked: stays ...
    assert env_step(m, s, CW, rng)[2] == -10.0  # ... and that is a revisit


def test_visits_within_a_simulation_count_as_revisits(corridor):
    m = model(corridor)
    m.visit(0)
    out = _one_simulation(m.params, m.state(1, 0), np.array([BWD, FWD, FWD]), address(make_rng(0)))
    assert [x[2] for x in out] == [-10.0, -1.0, 1000.0]  # 0 visited (real), 1 new in this sim, 2 finds
    out = _one_simulation(m.params, m.state(1, 0), np.array([BWD, FWD, BWD]), address(make_rng(0)))
    assert [x[2] for x in out] == [-10.0, -1.0, -10.0]
    out = _one_simulation(m.params, m.state(1, 0), np.array([BWD]), address(make_rng(0)))
    assert out[0][2] == -10.0  # stamps of the previous simulation do not leak


def test_detector_model_in_simulation(corridor):
    det = DetectorModelConfig(miss_probability=0.3, false_positive_probability=0.1)
    m, rng = model(corridor, detector=det), make_rng(1)
    seen = [env_step(m, m.state(1, 0), FWD, rng) for _ in range(20000)]  # pose 2 sees cell 0
    hits = np.array([o for _, o, _, _ in seen])
    assert abs(hits.mean() - 0.7) < 0.015
    assert all(t == (o == 1) for _, o, _, t in seen)  # ends only when seen and detected
    unseen = np.array([env_step(m, m.state(0, 0), FWD, rng)[1] for _ in range(20000)])  # pose 1 misses cell 0
    assert abs(unseen.mean() - 0.1) < 0.01


def test_with_error_rates_a_revisited_pose_observes_nothing_new(corridor):
    """AVD's frames are fixed: a pose stood on before, in the real run or earlier in the same
    simulation, shows its silent frame again, however often the detector would misfire or miss."""
    det = DetectorModelConfig(miss_probability=0.3, false_positive_probability=0.5)
    m = model(corridor, detector=det)
    m.visit(2)  # the real run stood at pose 2, which sees cell 0
    rng = make_rng(3)
    again = [env_step(m, m.state(1, 0), FWD, rng) for _ in range(2000)]
    assert all(x[1:] == (0, -10.0, False) for x in again)
    rng = address(make_rng(4))
    for seed in range(50):  # within one simulation: back to pose 1 (target at cell 1, seen from pose 1) finds nothing
        out = _one_simulation(m.params, m.state(0, 0), np.array([FWD, BWD, FWD]), rng)
        assert out[2][1:] == (0, -10.0, False)


def test_model_rejects_inconsistent_inputs(corridor):
    graph, vis = corridor
    with pytest.raises(ValueError, match="poses"):
        ActiveSearch(graph.transitions(POMP_ACTIONS)[:2], vis)
    with pytest.raises(ValueError, match="rollout"):
        ActiveSearch(graph.transitions(POMP_ACTIONS), vis, rollout_policy="greedy")


# -- the exact belief --------------------------------------------------------------------------


def test_exact_posterior_matches_brute_force_bayes():
    rng = np.random.default_rng(0)
    dense = rng.random((6, 9)) < 0.4
    vis = VisibilityCache.from_dense(np.arange(9), dense)
    prior = rng.random(9)
    miss, fp = 0.2, 0.05
    b = CategoricalBelief(prior, vis, miss, fp)
    history = [(0, 0), (3, 1), (5, 0), (3, 1), (1, 0)]
    for pose, obs in history:
        assert not b.update(pose, obs)
    post = prior / prior.sum()
    for pose, obs in history:
        lik = np.where(dense[pose], 1 - miss if obs else miss, fp if obs else 1 - fp)
        post = post * lik
    np.testing.assert_allclose(b.probs, post / post.sum(), rtol=1e-12)
    assert b.entropy() == pytest.approx(entropy(post / post.sum()))


def test_deterministic_posterior_eliminates_seen_cells(corridor):
    _, vis = corridor
    b = CategoricalBelief(None, vis)
    np.testing.assert_allclose(b.probs, [0.5, 0.5])
    b.update(1, 0)
    np.testing.assert_allclose(b.probs, [1.0, 0.0])


def test_contradicting_observation_recovers_instead_of_failing(corridor):
    _, vis = corridor
    b = CategoricalBelief(None, vis, recovery_error_probability=0.1)
    b.update(1, 0)  # cell 1 ruled out
    assert b.update(0, 1)  # a detection where nothing can be seen: impossible under the model
    assert b.recovered and np.isfinite(b.probs).all() and b.probs.sum() == pytest.approx(1.0)
    # recomputed with 10 % errors: the miss at pose 1 now only makes cell 1 less likely
    assert b.probs[0] > b.probs[1] > 0


def test_prior_validation(corridor):
    _, vis = corridor
    for bad in (np.ones(3), np.zeros(2), np.array([1.0, -1.0]), np.array([np.nan, 1.0])):
        with pytest.raises(ValueError):
            CategoricalBelief(bad, vis)


# -- the planner -------------------------------------------------------------------------------

SMALL = PlannerConfig(search=SearchConfig(n_simulations=256))


@pytest.mark.parametrize("kind", ["particles", "exact"])
def test_planner_walks_the_corridor_to_the_target(corridor, kind):
    graph, vis = corridor
    cfg = PlannerConfig(belief=BeliefConfig(kind=kind))
    p = ActiveSearchPlanner(graph, vis, cfg, seed=0, start_pose=0)
    a, stats = p.plan()
    assert p.action_names[a] == "forward"  # every other move is blocked: a revisit
    assert stats.simulations == 1024 and stats.value > 0 and stats.n_tree_nodes > 1 and not stats.reused_tree
    assert stats.belief_entropy == pytest.approx(np.log(2), abs=0.05)
    u = p.update(a, 1, 0)  # pose 1 sees cell 1: not there
    assert not u.recovered
    np.testing.assert_allclose(p.belief(), [1.0, 0.0])
    assert p.belief_entropy() == 0.0
    a, stats = p.plan()
    assert p.action_names[a] == "forward" and stats.reused_tree
    assert stats.value > 900  # the next move finds it for sure
    assert p.visited.tolist() == [True, True, False]


def test_planner_recovers_from_an_unexplained_detection(corridor):
    graph, vis = corridor
    p = ActiveSearchPlanner(graph, vis, SMALL, seed=0, start_pose=0)
    p.plan()
    p.update(FWD, 1, 0)
    p.plan()
    u = p.update(BWD, 0, 1)  # a false positive from a pose that sees no candidate cell
    assert u.recovered and u.n_kept == 0 and u.n_reinvigorated == SMALL.belief.n_particles
    b = p.belief()
    assert np.isfinite(b).all() and b.sum() == pytest.approx(1.0)
    a, stats = p.plan()  # and it keeps planning
    assert 0 <= a < 4 and not stats.reused_tree


def test_thin_particle_belief_is_reinvigorated_from_the_exact_posterior():
    dense = np.zeros((2, 10), dtype=bool)
    dense[1, :9] = True  # pose 1 sees all but cell 9
    vis = VisibilityCache.from_dense(np.arange(10), dense)
    from tests.planning.conftest import line_graph

    p = ActiveSearchPlanner(line_graph(2), vis, SMALL, seed=4, start_pose=0)
    u = p.update(FWD, 1, 0)
    assert not u.recovered and 0 < u.n_kept < 1024 and u.n_kept + u.n_reinvigorated == 1024
    np.testing.assert_array_equal(p.belief(), np.eye(10)[9])


def _episode(scene, cfg, seed, target, start, max_steps=40):
    vis = scene.visibility
    seers = {p for p in range(vis.n_poses) if target in vis.seen_from(p)}
    p = ActiveSearchPlanner(scene.pose_graph, vis, cfg, seed=seed, start_pose=start)
    actions = []
    for _ in range(max_steps):
        a, _ = p.plan()
        actions.append(a)
        nxt = int(p.transitions[p.pose, a])
        if nxt in seers:
            return actions, True
        p.update(a, nxt, 0)
    return actions, False


@pytest.mark.parametrize("kind", ["particles", "exact"])
def test_same_seed_same_actions(small_scene, kind):
    cfg = PlannerConfig(search=SearchConfig(n_simulations=128), belief=BeliefConfig(kind=kind))
    runs = [_episode(small_scene, cfg, seed, target=17, start=5, max_steps=12) for seed in (3, 3)]
    assert runs[0] == runs[1]


def test_planner_finds_targets_faster_than_a_random_walk(small_scene):
    vis, graph = small_scene.visibility, small_scene.pose_graph
    rng = np.random.default_rng(0)
    cases = [(int(rng.integers(vis.n_candidates)), int(rng.integers(graph.n_poses))) for _ in range(8)]
    cfg = PlannerConfig(search=SearchConfig(n_simulations=256), belief=BeliefConfig(kind="exact"))
    pomcp_steps, random_steps = [], []
    trans = graph.transitions(POMP_ACTIONS)
    for i, (target, start) in enumerate(cases):
        if any(target in vis.seen_from(p) for p in [start]):
            continue
        actions, found = _episode(small_scene, cfg, i, target, start)
        pomcp_steps.append(len(actions) if found else 40)
        pose, n = start, 0  # uniformly random moves
        while n < 40:
            pose = int(trans[pose, rng.integers(4)])
            n += 1
            if target in vis.seen_from(pose):
                break
        random_steps.append(n)
    assert len(pomcp_steps) >= 5
    # measured: POMCP [4, 24, 4, 3, 1, 11, 11], random walk [32, 19, 15, 34, 9, 37, 29]
    assert np.mean(pomcp_steps) < 0.6 * np.mean(random_steps), (pomcp_steps, random_steps)


def test_time_budget_and_no_reuse(small_scene):
    cfg = PlannerConfig(search=SearchConfig(time_budget_s=0.02, reuse_tree=False))
    p = ActiveSearchPlanner(small_scene.pose_graph, small_scene.visibility, cfg, seed=0, start_pose=0)
    a, s = p.plan()
    assert s.simulations >= 32 and s.seconds >= 0.02
    p.update(a, int(p.transitions[0, a]), 0)
    assert not p.plan()[1].reused_tree


def test_unexpected_next_pose_drops_the_tree(small_scene):
    p = ActiveSearchPlanner(small_scene.pose_graph, small_scene.visibility, SMALL, seed=0, start_pose=0)
    a, _ = p.plan()
    other = next(q for q in range(1, 50) if q != p.transitions[0, a])
    p.update(a, other, 0)
    assert p.pose == other and not p.plan()[1].reused_tree


def test_prior_and_observe(small_scene):
    k = small_scene.visibility.n_candidates
    prior = np.zeros(k)
    prior[[3, 7]] = [1.0, 3.0]
    cfg = PlannerConfig(belief=BeliefConfig(kind="exact"), search=SearchConfig(n_simulations=64))
    p = ActiveSearchPlanner(small_scene.pose_graph, small_scene.visibility, cfg, seed=0, start_pose=0, prior=prior)
    np.testing.assert_allclose(p.belief()[[3, 7]], [0.25, 0.75])
    u = p.observe(0)
    assert not u.recovered and p.belief().sum() == pytest.approx(1.0)


def test_from_bundle_reads_the_parts(small_scene):
    class Bundle:
        pose_graph = small_scene.pose_graph
        visibility = small_scene.visibility
        grid = None

    p = ActiveSearchPlanner.from_bundle(Bundle(), SMALL, seed=1, start_pose=2)
    assert p.pose == 2 and p.belief().shape == (small_scene.visibility.n_candidates,)


def test_bad_inputs_are_clear_errors(corridor):
    graph, vis = corridor
    with pytest.raises(PlanningInputError, match="start pose"):
        ActiveSearchPlanner(graph, vis, SMALL, start_pose=3)
    with pytest.raises(PlanningInputError, match="prior"):
        ActiveSearchPlanner(graph, vis, SMALL, prior=np.ones(5))
    p = ActiveSearchPlanner(graph, vis, SMALL)
    for args in ((FWD, 1, 2), (9, 1, 0), (FWD, 7, 0)):
        with pytest.raises(PompError):
            p.update(*args)


def test_unvisited_rollouts_and_custom_rewards_run(small_scene):
    cfg = PlannerConfig(
        rollout_policy="unvisited",
        rewards=RewardConfig(found_reward=100.0, step_reward=-2.0, revisit_reward=-5.0),
        search=SearchConfig(n_simulations=128, exploration_constant=50.0),
        detector=DetectorModelConfig(miss_probability=0.2, false_positive_probability=0.05),
    )
    p = ActiveSearchPlanner(small_scene.pose_graph, small_scene.visibility, cfg, seed=0, start_pose=0)
    assert p.engine.c == 50.0 and p.model.reward_range == 105.0
    a, s = p.plan()
    assert s.simulations == 128
    u = p.update(a, int(p.transitions[0, a]), 1)  # a (noisy) detection
    assert not u.recovered and p.belief().sum() == pytest.approx(1.0)


@njit
def _sees_all(params, n, k):
    out = np.zeros((n, k), dtype=np.bool_)
    for p in range(n):
        for t in range(k):
            out[p, t] = sees(params, p, t)
    return out


def test_bitset_and_binary_search_agree_with_the_cache(small_scene, monkeypatch):
    import planning.models.active_search as avs

    vis = small_scene.visibility
    dense = vis.to_scipy().toarray()
    trans = small_scene.pose_graph.transitions(POMP_ACTIONS)
    fast = ActiveSearch(trans, vis)
    monkeypatch.setattr(avs, "BITSET_MAX_BYTES", 0)
    slow = ActiveSearch(trans, vis)
    assert fast.params.use_bitset and not slow.params.use_bitset
    for m in (fast, slow):
        np.testing.assert_array_equal(_sees_all(m.params, vis.n_poses, vis.n_candidates), dense)


def test_exact_update_sums_as_numpy_does():
    # the compiled Bayes update replicates numpy's pairwise summation, so the posterior keeps the
    # bits the numpy code gave (planner runs stay byte-identical)
    from planning.belief import _pairwise_sum

    rng = np.random.default_rng(0)
    for n in [*range(0, 300), 1000, 5342, 8192, 8193, 100_003]:
        for a in (rng.random(n), rng.random(n) * 10.0 ** rng.integers(-30, 5, n)):
            assert _pairwise_sum(a) == a.sum(), n


def test_filter_refill_draws_as_sample_categorical():
    from planning.models.active_search import ActiveSearch
    from planning.rng import make_rng, sample_categorical

    rng = np.random.default_rng(1)
    dense = rng.random((5, 40)) < 0.5
    vis = VisibilityCache.from_dense(np.arange(40), dense)
    model = ActiveSearch(np.zeros((5, 1), dtype=np.int32), vis)
    targets = rng.integers(0, 40, 64)
    weights = rng.random(40)
    for obs in (0, 1):
        g1, g2 = make_rng(3), make_rng(3)
        out, kept = model.filter_targets(targets, 2, obs, 64, 80, g1, refill=weights)
        ref, kept2 = model.filter_targets(targets, 2, obs, 64, 80, g2)
        assert kept == kept2 < 64
        ref[kept2:] = sample_categorical(weights, 64 - kept2, g2)
        np.testing.assert_array_equal(out, ref)
        np.testing.assert_array_equal(g1, g2)
