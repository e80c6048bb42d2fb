"""The pipelines: everything that turns the libraries of `mapping`, `planning` and `docking` into
the toolkit's commands and artefacts. One sub-package per job:

- `pipelines.cli`: the click commands (``pomp-*``) and their one-line error handling;
- `pipelines.mapbuild`: ``pomp-build-map``'s orchestrator, its stage cache and one module per stage;
- `pipelines.episode`: one search episode (spec, runner, per-method policies, detectors, targets);
- `pipelines.evaluation`: ``pomp-eval`` (protocols, the success set, metrics, executors, the
  resumable episode store, the report);
- `pipelines.viz`: Rerun recordings and matplotlib figures, for people (nothing reads them back);
- `pipelines.env`: the Gymnasium environment ``pomp/AVDSearch-v0`` over the episode's step,
  registered on import of this package.
"""

from pipelines.env import register_envs as _register_envs

_register_envs()  # ``pomp/AVDSearch-v0`` (`pipelines.env`)
