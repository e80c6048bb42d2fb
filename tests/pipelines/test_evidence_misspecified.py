"""A mis-specified detector model (``noisy:declare=F``: the detector declares F times its true
rates) still ends every episode within its budget, by a decision of the rule, and its declared
model is what the planner and the hypotheses read."""

from __future__ import annotations

import pytest

from mapping.avd import load_scene
from pipelines.episode.context import EpisodeContext
from pipelines.episode.runner import play_episode
from pipelines.episode.spec import EpisodeSpec

TARGET = "tapatio_hot_sauce"
MAX_STEPS = 40


@pytest.mark.parametrize("declare", [0.5, 2.0])
@pytest.mark.parametrize("noise", ["miss=0.6,fp=0", "miss=0,fp=0.6"])
def test_rates_off_by_two_still_end_within_the_budget(tiny_scene, tiny_bundle, noise, declare):
    scene = load_scene(tiny_scene)
    starts = [im.name for im in scene.images][5::40][:3]
    for start in starts:
        spec = EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", f"noisy:{noise},seed=1,declare={declare:g}", MAX_STEPS, 0)
        ep = play_episode(spec)
        assert ep.result.metrics.path_length <= MAX_STEPS
        assert ep.steps[-1].action is None  # it stopped, at its own decision or at the budget's end


def test_the_declared_model_is_the_one_the_planner_reads(tiny_scene, tiny_bundle):
    start = load_scene(tiny_scene).images[0].name
    true = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", "noisy:miss=0.4,fp=0,seed=1", MAX_STEPS, 0))
    off = EpisodeContext.load(EpisodeSpec(str(tiny_bundle), TARGET, start, "pomp", "noisy:miss=0.4,fp=0,seed=1,declare=2", MAX_STEPS, 0))
    assert true.planner.detector.miss_probability == pytest.approx(0.4, abs=0.05)
    assert off.planner.detector.miss_probability == pytest.approx(2 * true.planner.detector.miss_probability)
