"""The false-positive handling's evidence: target hypotheses (association, live / confirmed / hold),
the verification config, and taking a false detection back from the belief."""

from __future__ import annotations

import numpy as np
import pytest

from common.config import load_config
from common.errors import ConfigError
from planning.belief import CategoricalBelief
from planning.config import PlannerConfig, VerificationConfig
from planning.hypotheses import Hypotheses, Probe, ray_point_distance_m
from planning.planner import ActiveSearchPlanner


def _probe(x, y, bearing_only=False, origin=(0.0, 0.0), direction=None):
    o = np.array([origin[0], origin[1], 1.0])
    p = np.array([x, y, 0.5])
    d = p - o if direction is None else np.asarray(direction, dtype=float)
    return Probe(p, o, d / np.linalg.norm(d), bearing_only)


def test_defaults_verify_and_the_paper_rule_is_one_switch_away():
    cfg = PlannerConfig()
    assert cfg.verification.enabled and cfg.verification.confirm_views == 2
    off = load_config(PlannerConfig, None, ["verification.enabled=false"])
    assert not off.verification.enabled and off.detector == cfg.detector  # the engine's model is untouched


@pytest.mark.parametrize("override", ["verification.agree_radius_m=0", "verification.confirm_views=0", "verification.view_margin=0.5",
                                      "verification.lower_factor=0", "verification.unseen_per_view=-1", "verification.last_guess_margin_moves=-3"])
def test_bad_verification_values_are_config_errors(override):
    with pytest.raises(ConfigError):
        load_config(PlannerConfig, None, [override])


def test_ray_point_distance():
    o, d = np.zeros(3), np.array([1.0, 0.0, 0.0])
    assert ray_point_distance_m(o, d, np.array([2.0, 0.3, 0.0]), 4.0) == pytest.approx(0.3)
    assert ray_point_distance_m(o, d, np.array([-1.0, 0.0, 0.0]), 4.0) == float("inf")  # behind
    assert ray_point_distance_m(o, d, np.array([5.0, 0.0, 0.0]), 4.0) == float("inf")  # beyond range


def test_association_is_nearest_first_one_box_per_hypothesis_and_frame():
    hyps = Hypotheses(VerificationConfig())
    first = hyps.assign([_probe(2.0, 0.0)], 4.0)
    assert [h.id for h in first] == [0]
    # Two boxes near hypothesis 0: the nearer backs it, the other is another object (a new hypothesis).
    second = hyps.assign([_probe(2.6, 0.0), _probe(2.1, 0.0)], 4.0)
    assert [h.id for h in second] == [1, 0]
    # Far away: a new one. Depth probes agree within agree_radius_m (1 m), bearing-only within 0.5 m.
    assert hyps.assign([_probe(5.0, 5.0)], 4.0)[0].id == 2
    assert hyps.assign([_probe(5.0, 5.8)], 4.0)[0].id == 2
    assert hyps.assign([_probe(5.0, 5.8, bearing_only=True, origin=(5.0, 10.0))], 4.0)[0].id == 3


def test_a_bearing_ray_through_the_estimate_agrees_even_if_its_size_guess_is_off():
    hyps = Hypotheses(VerificationConfig())
    hyps.assign([_probe(2.0, 0.0)], 4.0)
    # Seen from (0, 2) along the bearing to (2, 0), but guessed much nearer (1, 1)... or farther.
    near_guess = _probe(1.0, 1.0, bearing_only=True, origin=(0.0, 2.0), direction=(2.0, -2.0, -0.5))
    assert hyps.assign([near_guess], 4.0)[0].id == 0


def test_live_confirmed_and_hold():
    cfg = VerificationConfig(unseen_per_view=2.0, lone_unseen_per_view=4.0, confirm_views=2)
    hyps = Hypotheses(cfg)
    h = hyps.open(np.zeros(3))
    h.support.add(1)
    h.unseen.update({2, 3, 4})
    assert hyps.live(h) and not hyps.confirmed(h)  # alone: 3 < 4 * 1
    g = hyps.open(np.ones(3))
    g.support.update({5, 6})
    assert not hyps.live(h)  # with a rival: 3 >= 2 * 1
    assert hyps.confirmed(g) and hyps.best() is g
    hyps.hold(g)
    assert hyps.live(g) and not hyps.eligible(g) and hyps.best() is None
    g.support.add(7)  # one more agreeing view
    assert hyps.eligible(g) and hyps.best() is g
    assert hyps.likeliest() is g


def test_support_from_two_positions_makes_silent_views_weigh_less():
    cfg = VerificationConfig(unseen_per_view=2.0, lone_unseen_per_view=4.0, triangulated_unseen_per_view=8.0)
    hyps = Hypotheses(cfg, position_of=np.array([0, 0, 1] + [2] * 20))  # poses 0 and 1 share a position
    h = hyps.open(np.zeros(3))
    h.support = {0, 1}  # two views from one place
    h.unseen = set(range(3, 11))  # 8 silent views
    assert hyps.positions(h) == 1 and not hyps.live(h)  # alone: 8 >= 4 * 2
    h.support = {0, 2}  # two places
    assert hyps.positions(h) == 2 and hyps.live(h)  # 8 < 8 * 2
    h.unseen = set(range(3, 19))
    assert not hyps.live(h)  # 16 >= 8 * 2
    g = hyps.open(np.ones(3))  # a rival: the lone allowance goes, the two places' stays
    g.support = {20}
    h.unseen = set(range(3, 18))
    assert not hyps.lone() and hyps.live(h)  # 15 < 8 * 2
    h.support = {0, 1}
    assert not hyps.live(h)  # one place, with a rival: 15 >= 2 * 2
    one = Hypotheses(VerificationConfig(), position_of=None)  # without positions, poses count
    k = one.open(np.zeros(3))
    k.support = {0, 1}
    assert one.positions(k) == 2


def test_a_checkable_hypothesis_keeps_the_contradiction_rule_whatever_its_positions():
    hyps = Hypotheses(VerificationConfig(), position_of=np.arange(30))
    h = hyps.open(np.zeros(3))
    h.checkable, h.support, h.unseen, h.contradicted = True, {0, 1}, set(range(2, 28)), {2, 3}
    assert not hyps.live(h)  # contradicted as often as supported, however few the silent views weigh
    h.contradicted = {2}
    assert hyps.live(h)


def test_best_prefers_confirmed_then_support_then_recency():
    hyps = Hypotheses(VerificationConfig())
    a, b, c = (hyps.open(np.full(3, float(i))) for i in range(3))
    a.support, a.last_step = {1}, 5
    b.support, b.last_step = {2}, 9
    c.support, c.last_step = {3, 4}, 1
    assert hyps.best() is c
    c.support = {3}
    assert hyps.best() is b


def test_retract_takes_a_false_detection_back(corridor):
    graph, vis = corridor  # pose 1 sees cell 1, pose 2 sees cell 0
    b = CategoricalBelief(None, vis)
    b.update(1, 1)  # a detection at pose 1: the deterministic model puts all mass on cell 1
    assert np.allclose(b.probs, [0.0, 1.0])
    b.retract({1})
    assert np.allclose(b.probs, [0.5, 0.5]) and b.history == []
    b.update(2, 0)  # pose 2 sees cell 0 empty: that stays known after the next retraction
    b.update(1, 1)
    b.retract({1})
    assert np.allclose(b.probs, [0.0, 1.0]) and b.history == [(2, 0)]
    c = CategoricalBelief(None, vis)
    c.lower(np.array([1]), 0.25)
    assert np.allclose(c.probs, [0.8, 0.2]) and np.allclose(c.prior, [0.8, 0.2])
    c.lower(np.array([0, 1]), 0.5)  # never the whole support
    assert np.allclose(c.probs, [0.8, 0.2])


def test_planner_retract_redraws_particles_and_drops_the_tree(corridor):
    graph, vis = corridor
    planner = ActiveSearchPlanner(graph, vis, PlannerConfig(), seed=0, start_pose=0)
    planner.observe(0)
    planner.plan()
    planner.observe(1)  # an unexplained detection at pose 0 (it sees nothing): recovery
    planner.retract({0}, np.array([1]), 0.5)
    assert np.allclose(planner.exact.probs, [2 / 3, 1 / 3])
    assert set(np.unique(planner.particles)) <= {0, 1} and planner.particles.shape == (PlannerConfig().belief.n_particles,)
    assert not planner.plan()[1].reused_tree
