"""The evidence rule's parts (`pipelines.evidence`): its settings, the likelihoods of a position's
view against a hand computation, the posterior over hypotheses and "elsewhere", association, and
the values its decisions compare."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.errors import ConfigError
from pipelines.episode.detectors.model import DetectorModel
from pipelines.episode.settings import episode_settings, parse_episode_settings
from pipelines.evidence.config import EvidenceConfig
from pipelines.evidence.hypotheses import Hypotheses, Probe, ray_point_distance_m
from pipelines.evidence.model import MIN_PLACE_FALSE_POSITIVE, EvidenceModel
from pipelines.evidence.value import Outlook, after_silent_destination, dock_value, move_cost


def _probe(x, y, bearing_only=False, origin=(0.0, 0.0), direction=None):
    o = np.array([origin[0], origin[1], 1.0])
    p = np.array([x, y, 0.5])
    d = p - o if direction is None else np.asarray(direction, dtype=float)
    return Probe(p, o, d / np.linalg.norm(d), bearing_only)


def _hypotheses(model=None, cells=None, positions=(0, 0, 1, 1, 2, 2)):
    model = model or EvidenceModel(miss=0.2, view_miss=0.3, place_false_positive=0.05, contradiction=0.1)
    cells = np.array([[0.0, 0.0], [2.0, 0.0], [5.0, 5.0], [9.0, 9.0]]) if cells is None else cells
    return Hypotheses(EvidenceConfig(), model, cells, np.array(positions), max(positions) + 1)


# -- settings -------------------------------------------------------------------------------------
def test_the_paper_rule_is_one_switch_away_and_old_keys_say_where_they_went():
    assert EvidenceConfig().enabled
    settings, notices = parse_episode_settings(["planner.verification.enabled=false"])
    assert not settings.evidence.enabled and notices == ["--set planner.verification.enabled=false: an old form; use --set evidence.enabled=false"]
    with pytest.raises(ConfigError, match="lower_factor is gone"):
        parse_episode_settings(["planner.verification.lower_factor=0.2"])


@pytest.mark.parametrize("override", ["evidence.agree_radius_m=0", "evidence.view_margin=0.5", "evidence.view_miss_probability=0",
                                      "evidence.view_miss_probability=1", "evidence.bearing_agree_radius_m=nan"])
def test_bad_evidence_values_are_config_errors(override):
    with pytest.raises(ConfigError):
        episode_settings([override])


# -- the likelihoods ------------------------------------------------------------------------------
def test_log_likelihood_ratios_match_a_hand_computation():
    m = EvidenceModel(miss=0.2, view_miss=0.3, place_false_positive=0.05, contradiction=0.1)
    me = 0.3 + 0.7 * 0.2  # 0.44
    assert m.silent_given_true == pytest.approx(me)
    assert m.log_likelihood_ratio("agree", False) == pytest.approx(math.log(0.56 / 0.05))
    assert m.log_likelihood_ratio("silent", False) == pytest.approx(math.log(0.44 / 0.95))
    # a checkable hypothesis: a false one's confuser shows as itself with probability 1 - g
    assert m.log_likelihood_ratio("silent", True) == pytest.approx(math.log(0.44 * 0.9 / (0.95 * 0.3)))
    assert m.log_likelihood_ratio("contradict", True) == pytest.approx(math.log(0.44 * 0.1 / (0.95 * 0.7)))
    with pytest.raises(ValueError):
        m.log_likelihood_ratio("contradict", False)  # nothing can contradict a plain hypothesis
    assert m.in_view_after_silence() == pytest.approx(0.7 * 0.2 / 0.44)


def test_the_place_false_positive_rate_follows_the_clutter(tiny_scene):
    from mapping.avd import load_scene
    from pipelines.evidence.model import clutter

    scene = load_scene(tiny_scene)
    tid = frozenset({scene.instance_ids["tapatio_hot_sauce"]})
    n = clutter(scene, tid)
    model = EvidenceModel.of(DetectorModel(0.0, 0.2), EvidenceConfig(), scene, tid)
    assert model.place_false_positive == pytest.approx(1 - 0.8 ** (1 / n))  # the per-box Q of a per-frame 0.2
    exact = EvidenceModel.of(DetectorModel(0.0, 0.0), EvidenceConfig(), scene, tid)
    assert exact.place_false_positive == MIN_PLACE_FALSE_POSITIVE  # gt: a detection is certain
    assert 0.0 <= exact.contradiction <= 1.0


def test_the_posterior_matches_a_hand_computation():
    hyps = _hypotheses()  # four candidate cells, poses 0-5 at positions 0, 0, 1, 1, 2, 2
    (h,), opened = hyps.assign([_probe(2.0, 0.0)], 8.0)
    assert opened == [h]
    hyps.record(h, 0, "agree")
    hyps.record(h, 1, "silent")  # the same position: its most telling view (agree) counts
    hyps.record(h, 2, "silent")
    hyps.viewed(0, np.array([0, 1]), [h])  # cell 1 lies within h, cell 0 was silent from position 0
    me = 0.44
    log_h = math.log(1 / 4) + math.log(0.56 / 0.05) + math.log(me / 0.95)  # its disc holds 1 of 4 cells
    e = (me ** 1 + 1 + 1) / 4  # cells 0 (silent once), 2 and 3 (never seen)
    post, p_else = hyps.posteriors()
    assert post[0] == pytest.approx(math.exp(log_h) / (math.exp(log_h) + e))
    assert p_else == pytest.approx(1 - post[0])
    assert hyps.belief()[2] == pytest.approx(me + 2)  # the effective unexplored cells, E N
    assert hyps.summary(h, post[0])["positions"] == {"agree": 1, "contradict": 0, "silent": 1}


def test_agreeing_views_from_more_positions_raise_the_posterior_and_silence_lowers_it():
    hyps = _hypotheses()
    (h,), _ = hyps.assign([_probe(2.0, 0.0)], 8.0)
    hyps.record(h, 0, "agree")
    one = hyps.posteriors()[0][0]
    hyps.record(h, 2, "agree")
    two = hyps.posteriors()[0][0]
    hyps.record(h, 4, "silent")
    assert one < two and hyps.posteriors()[0][0] < two


def test_the_belief_follows_every_change_of_the_evidence_it_is_kept_for():
    """`belief` is computed once per state of the evidence: moving an estimate (the policy writes
    h.xyz_m), a silent view, a new outcome or a new hypothesis each give the fresh figure."""
    hyps = _hypotheses()
    (h,), _ = hyps.assign([_probe(2.0, 0.0)], 8.0)
    hyps.record(h, 0, "agree")

    def fresh():
        return hyps._belief()

    steps = [lambda: None, lambda: setattr(h, "xyz_m", np.array([5.0, 5.0, 0.5])), lambda: hyps.viewed(2, np.array([0, 1]), []),
             lambda: hyps.record(h, 4, "silent"), lambda: hyps.assign([_probe(9.0, 9.0)], 8.0)]  # fmt: skip
    seen = []
    for change in steps:
        change()
        post, p_else, cells = hyps.belief()
        want = fresh()
        np.testing.assert_array_equal(post, want[0])
        assert (p_else, cells) == (want[1], want[2])
        seen.append((tuple(post), p_else))
    assert len(set(seen[1:])) == len(seen) - 1  # each change moved it


def test_a_scenes_box_statistics_are_computed_once_per_scene_and_target(tiny_scene, monkeypatch):
    from mapping.avd import load_scene
    from pipelines.evidence import model as evidence_model

    scene = load_scene(tiny_scene)
    tid = frozenset({scene.instance_ids["tapatio_hot_sauce"]})
    want = (evidence_model.clutter(scene, tid), evidence_model.contradiction_likelihood(scene, tid))
    calls = []
    real = evidence_model.clutter
    monkeypatch.setattr(evidence_model, "clutter", lambda s, t: calls.append(t) or real(s, t))
    assert evidence_model.scene_statistics(scene, tid) == want
    assert evidence_model.scene_statistics(scene, set(tid)) == want
    assert len(calls) == 1
    assert evidence_model.scene_statistics(load_scene(tiny_scene), tid) == want  # another scene object: computed for it
    assert len(calls) == 2


# -- association -----------------------------------------------------------------------------------
def test_ray_point_distance():
    o, d = np.zeros(3), np.array([1.0, 0.0, 0.0])
    assert ray_point_distance_m(o, d, np.array([2.0, 0.3, 0.0]), 4.0) == pytest.approx(0.3)
    assert ray_point_distance_m(o, d, np.array([-1.0, 0.0, 0.0]), 4.0) == float("inf")  # behind
    assert ray_point_distance_m(o, d, np.array([5.0, 0.0, 0.0]), 4.0) == float("inf")  # beyond range


def test_association_is_nearest_first_one_box_per_hypothesis_and_frame():
    hyps = _hypotheses()
    first, _ = hyps.assign([_probe(2.0, 0.0)], 4.0)
    assert [h.id for h in first] == [0]
    # Two boxes near hypothesis 0: the nearer backs it, the other is another object (a new hypothesis).
    second, opened = hyps.assign([_probe(2.6, 0.0), _probe(2.1, 0.0)], 4.0)
    assert [h.id for h in second] == [1, 0] and [h.id for h in opened] == [1]
    # Far away: a new one. Depth probes agree within agree_radius_m (1 m), bearing-only within 0.5 m.
    assert hyps.assign([_probe(5.0, 5.0)], 4.0)[0][0].id == 2
    assert hyps.assign([_probe(5.0, 5.8)], 4.0)[0][0].id == 2
    assert hyps.assign([_probe(5.0, 5.8, bearing_only=True, origin=(5.0, 10.0))], 4.0)[0][0].id == 3


def test_a_bearing_ray_through_the_estimate_agrees_even_if_its_size_guess_is_off():
    hyps = _hypotheses()
    hyps.assign([_probe(2.0, 0.0)], 4.0)
    near_guess = _probe(1.0, 1.0, bearing_only=True, origin=(0.0, 2.0), direction=(2.0, -2.0, -0.5))
    assert hyps.assign([near_guess], 4.0)[0][0].id == 0


# -- values ----------------------------------------------------------------------------------------
def test_the_values_its_decisions_compare():
    assert move_cost(1000.0, -1.0) == pytest.approx(0.001)
    assert dock_value(0.8, 0.7, 10, 0.001) == pytest.approx(0.8 * 0.7 - 0.01)
    # s_h after a silent destination: gone for a detector that never misses, kept where it often does
    assert after_silent_destination(0.7, 0.0) == 0.0
    assert after_silent_destination(0.7, 0.8) == pytest.approx(0.56 / (0.56 + 0.3))
    out = Outlook(moves_left=50, p_elsewhere=0.4, effective_unexplored_cells=200, cells_per_move=2.0, move_cost=0.001, miss=0.0, view_miss=0.3)
    assert out.moves_to_explore == pytest.approx(100.0)
    assert out.search_value == pytest.approx(0.4 * 0.7 * 0.5 - 0.05)  # half the rest seen in the moves left
    late = Outlook(moves_left=2, p_elsewhere=0.4, effective_unexplored_cells=200, cells_per_move=2.0, move_cost=0.001, miss=0.0, view_miss=0.3)
    assert late.search_value < dock_value(0.3, 0.7, 2, 0.001)  # the budget's end makes a weak hypothesis the better bet


def test_a_certain_detector_reports_one_object():
    """With no false positives declared, every detection is the target's: one hypothesis, however
    far apart the single-view estimates lie (its localiser resolves them, as the paper's rule does)."""
    certain = EvidenceModel(miss=0.5, view_miss=0.3, place_false_positive=MIN_PLACE_FALSE_POSITIVE, contradiction=0.1)
    hyps = _hypotheses(model=certain)
    first, opened = hyps.assign([_probe(2.0, 0.0)], 8.0)
    second, again = hyps.assign([_probe(5.0, 5.0)], 8.0)
    assert first == second and len(opened) == 1 and not again and len(hyps.items) == 1
