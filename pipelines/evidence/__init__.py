"""The false-positive handling, in one place (config group ``evidence``): target hypotheses, their
evidence as log-odds under the episode detector's model, and the decisions taken from them.

- `config`: `EvidenceConfig`, the ``evidence.*`` settings (``evidence.enabled=false``: the paper's
  rule, the first localised detection ends the search).
- `model`: `EvidenceModel`, the detector model (`pipelines.episode.detectors.model`) as the
  likelihoods of one position's view of a hypothesis.
- `hypotheses`: where detections say the target is, and each place's posterior.
- `value`: commit, stop, give up and last guess, from one comparison of expected values.
- `policy`: `EvidenceSearchThenDock`, the policy of ``pomp`` and ``partial-pomp`` that uses them.
"""
