"""A target the detector shows once (every other box of it missed): the false-positive handling
cannot confirm it, so it resumes the search; once the search has seen nearly every candidate cell
(``verification.guess_unexplored_fraction``) it goes back for a last guess at the lone hypothesis
instead of searching on until the end of the budget. And a second look is only taken nearby
(``verification.look_again_max_moves``)."""

from __future__ import annotations

import numpy as np
import pytest

from mapping.bundle import load_bundle
from pipelines.episode.runner import play_episode
from pipelines.episode.spec import EpisodeSpec
from pipelines.methods.verified import LAST_GUESS_WINDOW
from tests.pipelines.conftest import SEEN_ONCE_TARGET as TARGET
from tests.pipelines.scenes import planner_settings

MAX_STEPS = 100


def _episode(bundle, seen_once, overrides=()):
    path, start = seen_once
    return play_episode(EpisodeSpec(str(bundle), TARGET, start, "pomp", f"file:{path}", MAX_STEPS, 0, planner_settings(overrides)))


def _events(ep):
    return [(s.step, s.evidence["event"]) for s in ep.steps if s.evidence["event"]]


def test_the_lone_hypothesis_gets_an_early_last_guess_once_the_map_is_searched(tiny_bundle, seen_once):
    early = _episode(tiny_bundle, seen_once)
    late = _episode(tiny_bundle, seen_once, ("verification.guess_unexplored_fraction=none",))
    ev_early, ev_late = _events(early), _events(late)
    assert any(e.startswith(("not in view", "needs another view", "dropped")) for _, e in ev_early), ev_early  # one view cannot confirm it
    guess = [t for t, e in ev_early if e.startswith("last guess")]
    assert guess and guess[0] < MAX_STEPS - LAST_GUESS_WINDOW, ev_early  # not the budget's guess
    # at that step the frames so far had seen nearly every candidate cell
    vis = load_bundle(tiny_bundle, check_scene=False).visibility
    names = {s.pose for s in early.steps[: guess[0] + 1]}
    seen = np.zeros(vis.n_candidates, dtype=bool)
    graph_names = list(load_bundle(tiny_bundle, check_scene=False).pose_graph.image_names)
    for name in names:
        seen[vis.seen_from(graph_names.index(name))] = True
    assert seen.mean() >= 0.9
    late_guess = [t for t, e in ev_late if e.startswith("last guess")]
    assert not late_guess or late_guess[0] >= MAX_STEPS - LAST_GUESS_WINDOW, ev_late
    assert early.result.metrics.success
    assert early.result.metrics.path_length < late.result.metrics.path_length


def test_a_second_look_is_only_taken_nearby(tiny_bundle, seen_once):
    looked = 0
    for limit in (1, 4):
        ep = _episode(tiny_bundle, seen_once, (f"verification.look_again_max_moves={limit}",))
        ev = _events(ep)
        looked += sum(e.startswith("looking again") for _, e in ev)
        for (t, e), nxt in zip(ev, ev[1:] + [(len(ep.steps), None)]):
            if e.startswith("looking again"):
                assert nxt[0] - t <= limit + 1, ev  # reached the next destination within the bound
    assert looked  # the rule was exercised


def test_optional_keys_are_switched_off_with_none():
    from common.config import load_config
    from planning.config import PlannerConfig

    cfg = load_config(PlannerConfig, None, ["verification.guess_unexplored_fraction=none", "verification.look_again_max_moves=None"])
    assert cfg.verification.guess_unexplored_fraction is None and cfg.verification.look_again_max_moves is None
    with pytest.raises(Exception, match="must be in"):
        load_config(PlannerConfig, None, ["verification.guess_unexplored_fraction=1.5"])
