"""Gymnasium environments over the toolkit's episodes: ``pomp/AVDSearch-v0``
(`pipelines.env.avd_search.AVDSearchEnv`), whose step is the episode's own
(`pipelines.episode.stepper.EpisodeStepper`) and whose observation (`pipelines.env.observation`)
is also what an outside policy sees inside ``pomp-eval`` (`pipelines.methods.outside`).

`register_envs` runs when `pipelines` is imported, so ``gymnasium.make("pomp/AVDSearch-v0",
bundle=...)`` works after ``import pipelines``, and ``gymnasium.make("pipelines:pomp/AVDSearch-v0",
bundle=...)`` works with nothing imported: Gymnasium 1.x imports the module named before the colon
(it has no entry-point discovery of plug-in environments since 1.0; see docs/gymnasium.md).
This module imports nothing of the toolkit, so that registration costs only Gymnasium's import.
"""

from __future__ import annotations

#: The environment's Gymnasium id.
ENV_ID = "pomp/AVDSearch-v0"
#: Where Gymnasium finds its class (imported on the first ``gymnasium.make``).
ENTRY_POINT = "pipelines.env.avd_search:AVDSearchEnv"


def register_envs() -> None:
    """Register ``pomp/AVDSearch-v0`` with Gymnasium (once; a second call changes nothing)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)
