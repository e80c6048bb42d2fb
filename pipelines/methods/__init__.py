"""The built-in methods, one module each; each registers itself in `pipelines.episode.registry`
when imported (the registry lists this package, so a new module here is a new method):

- `random_walk`: ``random``, AVD's random baseline;
- `partial_pomp`: ``partial-pomp``, POMCP search then docking without replanning;
- `pomp`: ``pomp``, the paper's method (search, docking with replanning, the false-positive
  handling of `verified`);
- `pomp_online`: ``pomp-online``, the search without a prior map.

`search_then_dock` and `verified` are the policies ``pomp`` and ``partial-pomp`` share; they
register nothing.
"""
