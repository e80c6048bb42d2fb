"""Object detectors for `pomp-run` and `pomp-eval` (``--detector SPEC``), one module per kind.

Every detector answers ``detect(image_name, target_ids) -> list[Detection]``: the boxes it
reports *as the target* in that frame (instance id in `target_ids`), best first (score
descending, then larger box, then position). The observation of the POMDP is "this list is not
empty". Specs:

``gt``
    The target's ground-truth boxes in the frame (the paper's ideal detector), score 1.
``noisy:miss=R,fp=Q,seed=S[,model=counts|per-box]``
    Ground truth corrupted as in the paper's robustness study (its Figure 4). ``model=counts``
    (the default, the paper's definition): for a target with N ground-truth boxes in the scene,
    exactly ``round(R * N)`` of them are removed and exactly ``round(Q * N)`` boxes of other
    instances (AVD's id 0, "background", excluded) are relabelled as the target, both subsets
    drawn once per (scene, target, seed), so every episode of a target sees the same noisy scene
    (`pipelines.episode.detectors.noisy.draw_noisy_scene`). ``model=per-box``: each of the
    target's boxes is dropped with probability R and each other instance's box relabelled with
    probability Q, independently, with the draws fixed per frame for a seed: frame ``f`` uses
    ``numpy.random.default_rng([S, crc32(f)])`` and one uniform number per box of the frame in
    annotation order. Keys may be omitted (R, Q, S default 0); R, Q in [0, 1].
``file:PATH[,threshold=T,model=M.json]``
    Precomputed detections, a JSON object (see `load_detections_file` for the schema),
    ``{image_name: [[xmin, ymin, xmax, ymax, instance_id, score], ...]}``; boxes scoring below T
    (default 0.5) are dropped. Frames not in the file have no detections.
``torchscript:PATH[,threshold=T,device=auto,model=M.json]``
    A TorchScript module run on the frames. Input: float32 ``(1, 3, H, W)`` RGB in [0, 1] (the
    full AVD colour image). Output: a tensor ``(N, 6)`` of ``[xmin, ymin, xmax, ymax,
    instance_id, score]`` in that image's pixels. Raw outputs are cached on disk, keyed by the
    model's and the frame's bytes (`pipelines.episode.detectors.torchscript`), so a frame is never
    run twice (also across runs and scenes); the threshold applies when reading. ``device=auto``
    uses CUDA when torch sees a GPU.

Boxes from files and models are rounded to integer pixels and clipped to the image.

Every detector also declares its *detector model*, the per-frame miss and false-positive
probabilities of its output (`pipelines.episode.detectors.model`; ``detector.model`` pooled over the
scene's present targets, ``detector.model_for(target_ids)`` for one): ``gt`` is exact (0 / 0), a
``noisy:`` detector derives them from its noise model (`pipelines.episode.detectors.rates`), and a
``file:`` or ``torchscript:`` detector reads them from the model file ``model=M.json`` (written by
``pomp-data calibrate-detector``; its sha256 is part of the detector's fingerprint), else takes
the stated default `UNCALIBRATED` (0 / 0). (``noisy:``'s own ``model=`` names its noise model.)
Bad specs, files and models raise `PompError` subclasses with one line naming what is wrong.
"""

from __future__ import annotations

from pipelines.episode.detectors.base import Detection, Detector
from pipelines.episode.detectors.ground_truth import GroundTruthDetector
from pipelines.episode.detectors.model import EXACT, UNCALIBRATED, DetectorModel, detector_model, planner_detector_config, planning_model
from pipelines.episode.detectors.noisy import NOISE_MODELS, NoisyDetector, PerBoxNoisyDetector
from pipelines.episode.detectors.parse import DETECTOR_KINDS, parse_detector
from pipelines.episode.detectors.precomputed import FileDetector, load_detections_file
from pipelines.episode.detectors.torchscript import TorchScriptDetector, default_cache_dir

__all__ = [
    "DETECTOR_KINDS", "EXACT", "NOISE_MODELS", "UNCALIBRATED", "Detection", "Detector", "DetectorModel", "FileDetector",
    "GroundTruthDetector", "NoisyDetector", "PerBoxNoisyDetector", "TorchScriptDetector", "default_cache_dir", "detector_model",
    "load_detections_file", "parse_detector", "planner_detector_config", "planning_model",
]
