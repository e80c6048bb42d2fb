"""The built-in methods, one module each; each registers itself in `pipelines.episode.registry`
when imported (the registry lists this package, so a new module here is a new method):

- `random_walk`: ``random``, AVD's random baseline;
- `partial_pomp`: ``partial-pomp``, POMCP search then docking without replanning;
- `pomp`: ``pomp``, the paper's method (search, docking with replanning, the false-positive
  handling of `pipelines.evidence`);
- `pomp_online`: ``pomp-online``, the search without a prior map.

`search_then_dock` is the paper's policy ``pomp`` and ``partial-pomp`` share (with the evidence
rule, its subclass `pipelines.evidence.policy.EvidenceSearchThenDock`); it registers nothing.
"""
