from __future__ import annotations

import pytest

from pipelines.avdb.metrics import EpisodeMetrics, compute_metrics, summarise, summarise_rows


def test_success_path_and_spl():
    m = compute_metrics([0, 1, 2, 2, 5], {5, 9}, shortest_path_length=3, detected_at_step=2, planning_seconds=[0.1, 0.3])
    assert m == EpisodeMetrics(True, False, 4, 3, 3, 0.75, 2, pytest.approx(0.2))
    assert set(m.to_dict()) == {"success", "eat_success", "path_length", "shortest_path_length", "closest_path_length", "spl_ratio",
                                "detected_at_step", "planning_step_seconds"}


def test_failure_and_no_detection():
    m = compute_metrics([0, 1, 2], {5}, 2, None, [])
    assert (m.success, m.path_length, m.spl_ratio, m.detected_at_step, m.planning_step_seconds) == (False, 2, 0.0, -1, 0.0)


def test_start_at_destination_is_spl_one():
    m = compute_metrics([5], [5], 0, 0, 0.0)
    assert (m.success, m.path_length, m.spl_ratio) == (True, 0, 1.0)
    with pytest.raises(ValueError):
        compute_metrics([], [5], 0, 0, 0.0)


def test_optimal_path_has_spl_one_and_summary():
    ms = [
        compute_metrics([0, 1, 2], {2}, 2, 0, [0.0]),  # optimal
        compute_metrics([0, 1, 0, 1, 2], {2}, 2, 1, [0.0]),  # twice as long
        compute_metrics([0, 1], {2}, 2, -1, [0.0]),  # failure
    ]
    assert [m.spl_ratio for m in ms] == [1.0, 0.5, 0.0]
    s = summarise(ms)
    assert s.n_episodes == 3 and s.n_success == 2 and s.sr == pytest.approx(2 / 3)
    assert s.apl == 3.0 and s.asppl == 0.75 and s.asppl_std == pytest.approx(0.25)
    none = summarise([ms[2]])
    assert none.sr == 0.0 and none.apl is None and none.asppl is None and none.asppl_std is None
    assert summarise([]).sr is None


def test_row_round_trip_gives_the_same_summary():
    """What the report reads back from episodes.csv summarises like the metrics themselves."""
    ms = [compute_metrics([0, 1, 2], {2}, 2, 0, [0.01]), compute_metrics([0, 1, 0, 1, 2], {2}, 2, 1, [0.02])]
    rows = [{k: str(int(v) if isinstance(v, bool) else v) for k, v in m.to_dict().items()} for m in ms]
    assert [EpisodeMetrics.from_row(r) for r in rows] == ms
    assert summarise_rows(rows) == summarise(ms).to_dict()


def test_blocked_moves_count_as_moves():
    """AVD's evaluator counts every action, a blocked one (the agent stays) included."""
    m = compute_metrics([0, 0, 1, 1, 2], {2}, 2, 0, [0.0])
    assert m.path_length == 4 and m.spl_ratio == 0.5


def test_eat_criterion_and_the_closest_variant():
    from pipelines.avdb.metrics import box_iou, eat_succeeds

    assert box_iou((0, 0, 9, 9), (0, 0, 9, 9)) == 1.0 and box_iou((0, 0, 9, 9), (10, 10, 19, 19)) == 0.0
    assert box_iou((0, 0, 9, 9), (5, 0, 14, 9)) == pytest.approx(50 / 150)
    assert eat_succeeds((0, 0, 9, 9), [(5, 0, 14, 9)]) and not eat_succeeds((0, 0, 9, 9), [(7, 0, 16, 9)])
    assert not eat_succeeds(None, [(0, 0, 9, 9)])
    ms = [compute_metrics([0, 1, 2, 3], {3}, 2, 0, [0.0], closest_path_length=3, eat_success=False),  # avdb only
          compute_metrics([0, 1], {3}, 2, 0, [0.0], closest_path_length=2, eat_success=True)]  # eat only
    avdb, eat = summarise(ms, "avdb"), summarise(ms, "eat")
    assert (avdb.sr, avdb.apl, avdb.asppl, avdb.asppl_closest) == (0.5, 3.0, pytest.approx(2 / 3), 1.0)
    assert (eat.sr, eat.apl, eat.asppl, eat.asppl_closest) == (0.5, 1.0, None, None)  # EAT has no shortest path: 2/1 would be > 1
