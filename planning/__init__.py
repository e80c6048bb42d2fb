"""POMCP planning for active visual search: the compiled engine, the POMDP models and the belief.

Imports only `mapping` (bundle types), numpy and numba; never open3d, rerun or click.
"""

from planning import _jitcache

_jitcache.clear_if_stale()
