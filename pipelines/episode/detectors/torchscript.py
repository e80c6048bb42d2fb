"""A TorchScript detector (``torchscript:PATH``) with an on-disk cache of its raw outputs.

The cache lives under `default_cache_dir` (``$POMP_CACHE_DIR/detections``, else
``$XDG_CACHE_HOME/pomp/detections``, else ``~/.cache/pomp/detections``) and is keyed by content
only: one folder per model (sha256 of the model file) and preprocessing (`PREPROCESSING`), one
file per frame named by the sha256 of the colour image's bytes. The threshold applies when reading,
so it is no part of the key. Deleting the folder is always safe. A cache folder that cannot be
written is a one-line error naming it (and ``POMP_CACHE_DIR``), not a problem of the run folder.

A model may return at most `MAX_BOXES_PER_FRAME` boxes a frame; more is a one-line error, checked
on the output's shape before anything is converted or cached.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from pathlib import Path

import numpy as np

from common.atomic import atomic_write_text
from mapping.avd import AvdScene
from mapping.bundle import sha256_file
from common.config import canonical_json
from common.errors import ConfigError, DataError
from common.json_files import check_regular_file, read_json_file
from pipelines.episode.detectors.base import Detection, check_rows, rows_to_detections
from pipelines.episode.detectors.model import DetectorModel
from pipelines.episode.detectors.model_file import ModelFile, file_model_for

#: How a frame becomes the model's input (`TorchScriptDetector._run`); part of the cache key, so
#: change it whenever `_run` changes what the model sees.
PREPROCESSING = {"image": "full-resolution colour frame", "layout": "1x3xHxW", "channels": "RGB", "dtype": "float32", "scale": "1/255"}
PREPROCESSING_ID = hashlib.sha256(canonical_json(PREPROCESSING).encode()).hexdigest()[:8]
#: Most boxes a model may return for one frame. Detectors keep ~100 (torchvision's and Detectron2's
#: default detections per image), an AVD frame holds at most ~20 annotated instances (18 in
#: Home_003_2), so 10 000 leaves room for raw outputs without non-maximum suppression while
#: bounding a frame's cache entry (~0.6 MB of JSON) and its float64 copy (0.5 MB); a model gone
#: wrong (2e7 boxes: a 640 MB cache file a frame) is stopped before anything is converted.
MAX_BOXES_PER_FRAME = 10_000


def default_cache_dir() -> Path:
    """``$POMP_CACHE_DIR``, else ``$XDG_CACHE_HOME/pomp``, else ``~/.cache/pomp``; detections go under ``detections/``."""
    if os.environ.get("POMP_CACHE_DIR"):
        return Path(os.environ["POMP_CACHE_DIR"]) / "detections"
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "pomp" / "detections"


class TorchScriptDetector:
    """A TorchScript detector (``torchscript:``) with an on-disk cache of raw outputs (see the module).

    Attributes:
        network: the loaded TorchScript module (``model`` is the detector model, as on every detector).
        model_sha256: sha256 of the model file (hex).
        cache_dir: folder of this model's (and preprocessing's) cached frames.
        forward_calls: how many frames the model actually ran on (the cache makes it once each).
        model_file: its calibration (``model=M.json``), else None.
    """

    def __init__(self, scene: AvdScene, model_path: str | Path, threshold: float = 0.5, device: str = "auto",
                 cache_dir: str | Path | None = None, spec: str = "", model_file: ModelFile | None = None) -> None:
        import torch

        path = Path(model_path)
        if check_regular_file(path, DataError, "TorchScript model") is None:
            raise DataError(f"{path}: TorchScript model file not found")
        data = path.read_bytes()
        self.model_sha256 = hashlib.sha256(data).hexdigest()
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        try:
            self.device = torch.device(device)
        except RuntimeError as exc:
            raise ConfigError(f"detector device {device!r} is not a torch device ({exc})".splitlines()[0]) from None
        try:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="`torch.jit.load` is deprecated", category=DeprecationWarning)
                self.network = torch.jit.load(str(path), map_location=self.device)
        except Exception as exc:  # torch raises RuntimeError, ValueError, zip errors...: all mean "not loadable"
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise DataError(f"{path}: not a loadable TorchScript model ({msg})") from None
        self.network.eval()
        self.scene = scene
        self.threshold = float(threshold)
        self.spec = spec
        self.model_path = path
        root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        # Keyed by content only: the model's bytes and the preprocessing here, the frame's bytes
        # per entry. Two scenes that share a folder name never share boxes; a moved scene keeps them.
        self.cache_dir = root / f"{self.model_sha256[:16]}-{PREPROCESSING_ID}"
        self.forward_calls = 0
        self._memory: dict[str, np.ndarray] = {}
        self.model_file = model_file

    @property
    def model(self) -> DetectorModel:
        """Its per-frame rates: the model file's pooled ones (``model=M.json``), else `UNCALIBRATED`."""
        return file_model_for(self.model_file, self.scene, None)

    def model_for(self, target_ids: frozenset[int] | None) -> DetectorModel:
        """The model file's rates for a target, else `UNCALIBRATED`."""
        return file_model_for(self.model_file, self.scene, target_ids)

    def _cache_file(self, image_name: str) -> Path:
        """``<cache_dir>/<sha256 of the colour frame's bytes, 32 hex digits>.json``."""
        path = self.scene.rgb_path(image_name)
        try:
            digest = sha256_file(path)
        except OSError as exc:
            raise DataError(f"{path}: cannot read the frame ({exc.strerror})") from None
        return self.cache_dir / f"{digest[:32]}.json"

    def raw(self, image_name: str) -> np.ndarray:
        """float64 (N, 6) raw model output of a frame (every instance and score), cached."""
        if image_name in self._memory:
            return self._memory[image_name]
        self.scene.image(image_name)
        f = self._cache_file(image_name)
        rows = None
        try:
            cached = read_json_file(f, DataError, "cached detections") if f.is_file() else None
            rows = None if cached is None else check_rows(cached, str(f))
        except (DataError, OSError):
            rows = None  # a damaged cache entry is recomputed
        if rows is None:
            rows = self._run(image_name)
            try:
                self.cache_dir.mkdir(parents=True, exist_ok=True)
                atomic_write_text(f, json.dumps(rows.tolist()))
            except OSError as exc:
                raise DataError(f"{self.cache_dir}: cannot write the detections cache ({exc.strerror or exc}); "
                                "set POMP_CACHE_DIR to a writable folder") from None
        self._memory[image_name] = rows
        return rows

    def _run(self, image_name: str) -> np.ndarray:
        import torch

        rgb = self.scene.load_rgb(image_name)
        x = torch.from_numpy(np.ascontiguousarray(rgb.transpose(2, 0, 1))).to(torch.float32).div_(255.0)[None].to(self.device)
        try:
            with torch.inference_mode():
                y = self.network(x)
        except Exception as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise DataError(f"{self.model_path}: model failed on {image_name} ({msg})") from None
        self.forward_calls += 1
        if not isinstance(y, torch.Tensor) or y.ndim != 2 or y.shape[1] != 6:
            shape = tuple(y.shape) if isinstance(y, torch.Tensor) else type(y).__name__
            raise DataError(f"{self.model_path}: model output on {image_name} is {shape}, expected a tensor (N, 6) [xmin, ymin, xmax, ymax, instance_id, score]")
        if y.shape[0] > MAX_BOXES_PER_FRAME:
            raise DataError(f"{self.model_path}: model output on {image_name} has {y.shape[0]} boxes, more than the {MAX_BOXES_PER_FRAME} "
                            "a frame may have (keep the best boxes, e.g. after non-maximum suppression)")
        rows = y.detach().to("cpu", torch.float64).numpy()
        if not np.all(np.isfinite(rows)):
            raise DataError(f"{self.model_path}: model output on {image_name} has non-finite values")
        return rows

    def detect(self, image_name: str, target_ids: frozenset[int]) -> list[Detection]:
        k = self.scene.intrinsics
        return rows_to_detections(self.raw(image_name), target_ids, self.threshold, k.width, k.height)
