"""POMCP planning for active visual search: the compiled engine, the POMDP models and the belief.

Modules: `planner` (ActiveSearchPlanner, the API the episode runner uses), `config` (its frozen
dataclass configuration), `pomcp` (the engine), `belief` (exact categorical and particle
beliefs), `models` (active search, RockSample, Tiger), `validation` (episodes of the classic
POMDPs), `rng` (the seeded generator), `rawptr` (raw-pointer array access for compiled models),
`testing` (synthetic scenes for tests and benchmarks).

Imports only `mapping` (bundle types), numpy and numba; never open3d, rerun or click.
"""

from planning import _jitcache

_jitcache.clear_if_stale()
