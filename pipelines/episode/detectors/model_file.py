"""Detector model files (``file:PATH,model=M.json``, ``torchscript:PATH,model=M.json``): the one
reader and writer. ``pomp-data calibrate-detector`` writes them
(`pipelines.episode.detectors.calibrate`).

Schema (JSON object; `read_model_file` checks every key it reads)::

    {"format": "pomp-detector-model", "version": 1,
     "miss_probability": 0.31, "false_positive_probability": 0.04, "contradiction_likelihood": null,
     "samples": {"miss": {"events": 124, "trials": 400, "rate": 0.31, "interval_95": [0.27, 0.36]},
                 "false_positive": {...}},
     "pooling": "pooled" | "per-target",
     "per_target": {"<instance name>": {"miss_probability": ..., "false_positive_probability": ...,
                                        "contradiction_likelihood": null, "samples": {...}}, ...},
     "detector": "<the spec measured>", "detector_fingerprint": "...", "scenes": [...],
     "definition": "<what a miss and a false positive are>"}

Only ``format``, ``version`` and the two rates are required (a hand-written model is valid);
rates are probabilities in [0, 1], ``samples`` counts with ``0 <= events <= trials``.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.atomic import atomic_write_json
from common.errors import DataError
from mapping.avd import AvdScene
from pipelines.episode.detectors.model import UNCALIBRATED, DetectorModel, RateEstimate, measured_model

FORMAT = "pomp-detector-model"
VERSION = 1
POOLINGS = ("pooled", "per-target")
TOP_KEYS = ("format", "version", "miss_probability", "false_positive_probability", "contradiction_likelihood", "samples", "pooling",
            "per_target", "detector", "detector_fingerprint", "scenes", "definition")  # fmt: skip
RATE_KEYS = ("miss_probability", "false_positive_probability", "contradiction_likelihood", "samples")


@dataclass(frozen=True)
class ModelFile:
    """A model file, read.

    Attributes:
        path: where it was read from.
        sha256: sha256 of its bytes (hex): its identity in provenance, never its path.
        pooled: the rates over every target measured.
        pooling: ``pooled`` (one model for every target) or ``per-target`` (`per_target` too).
        per_target: instance name → its own rates (``per-target`` files only).
    """

    path: Path
    sha256: str
    pooled: DetectorModel
    pooling: str = "pooled"
    per_target: dict[str, DetectorModel] = field(default_factory=dict)

    def model_for(self, names: Iterable[str]) -> DetectorModel:
        """The model of a target standing for the instances `names`: with ``per-target`` rates for
        all of them, theirs (one instance: its own; several: their frames pooled), else `pooled`."""
        names = sorted(set(names))
        if self.pooling != "per-target" or not names or any(n not in self.per_target for n in names):
            return self.pooled
        models = [self.per_target[n] for n in names]
        if len(models) == 1:
            return models[0]
        if any(m.miss_estimate is None or m.false_positive_estimate is None for m in models):
            return self.pooled
        miss = sum((m.miss_estimate for m in models), RateEstimate(0, 0))  # type: ignore[misc]
        fp = sum((m.false_positive_estimate for m in models), RateEstimate(0, 0))  # type: ignore[misc]
        return measured_model(miss, fp, self.pooled.source)


def _prob(value: Any, where: str, optional: bool = False) -> float | None:
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise DataError(f"{where} is {value!r}, expected a probability in [0, 1]")
    return float(value)


def _estimate(block: Any, where: str) -> RateEstimate:
    if not isinstance(block, dict):
        raise DataError(f"{where} is {block!r}, expected an object {{\"events\": E, \"trials\": N}}")
    e, n = block.get("events"), block.get("trials")
    if not all(isinstance(v, int) and not isinstance(v, bool) for v in (e, n)) or not 0 <= e <= n:
        raise DataError(f"{where}: events {e!r} of trials {n!r}, expected integers with 0 <= events <= trials")
    return RateEstimate(e, n)


def _rates(block: Any, where: str, source: str) -> DetectorModel:
    """A rate block (`RATE_KEYS`) → `DetectorModel`."""
    if not isinstance(block, dict):
        raise DataError(f"{where} is {type(block).__name__}, expected an object of rates")
    for key in ("miss_probability", "false_positive_probability"):
        if key not in block:
            raise DataError(f"{where} has no {key!r}")
    miss = _prob(block["miss_probability"], f"{where}: miss_probability")
    fp = _prob(block["false_positive_probability"], f"{where}: false_positive_probability")
    contra = _prob(block.get("contradiction_likelihood"), f"{where}: contradiction_likelihood", optional=True)
    est = {}
    if block.get("samples") is not None:
        samples = block["samples"]
        if not isinstance(samples, dict) or set(samples) != {"miss", "false_positive"}:
            raise DataError(f"{where}: samples must be an object with keys 'miss' and 'false_positive'")
        est = {k: _estimate(samples[k], f"{where}: samples.{k}") for k in ("miss", "false_positive")}
    return DetectorModel(miss, fp, contra, source, est.get("miss"), est.get("false_positive"))  # type: ignore[arg-type]


def _header(data: Any, path: Path) -> None:
    if not isinstance(data, dict):
        raise DataError(f"{path}: expected a JSON object (a detector model file), got {type(data).__name__}")
    unknown = [k for k in data if k not in TOP_KEYS]
    if unknown:
        near = difflib.get_close_matches(unknown[0], TOP_KEYS, n=1, cutoff=0.0)
        raise DataError(f"{path}: unknown key {unknown[0]!r} in a detector model file" + (f"; did you mean {near[0]!r}?" if near else ""))
    if data.get("format") != FORMAT:
        raise DataError(f"{path}: not a detector model file (\"format\" is {data.get('format')!r}, expected {FORMAT!r})")
    if data.get("version") != VERSION:
        raise DataError(f"{path}: detector model version {data.get('version')!r} is not supported (expected {VERSION})")


def read_model_file(path: str | Path) -> ModelFile:
    """Read and check a model file (schema: the module docstring); `DataError` with one line naming
    the file and what is wrong."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: detector model file not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read detector model file ({exc.strerror})") from None
    try:
        data = json.loads(raw.decode())
    except UnicodeDecodeError:
        raise DataError(f"{path}: detector model file is not UTF-8 text") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    _header(data, path)
    sha = hashlib.sha256(raw).hexdigest()
    source = f"calibrated:{sha[:12]}"
    pooled = _rates({k: data[k] for k in RATE_KEYS if k in data}, str(path), source)
    pooling = data.get("pooling", "pooled")
    if pooling not in POOLINGS:
        raise DataError(f"{path}: pooling is {pooling!r}, expected one of {', '.join(POOLINGS)}")
    per_target_raw = data.get("per_target") or {}
    if not isinstance(per_target_raw, dict):
        raise DataError(f"{path}: per_target must be an object {{instance name: rates}}")
    if pooling == "per-target" and not per_target_raw:
        raise DataError(f"{path}: pooling is 'per-target' but per_target lists no instance")
    per_target = {str(n): _rates(b, f"{path}: per_target[{n!r}]", source) for n, b in per_target_raw.items()}
    return ModelFile(path, sha, pooled, pooling, per_target)


def write_model_file(path: str | Path, pooled: DetectorModel, per_target: dict[str, DetectorModel] | None = None, **meta: Any) -> Path:
    """Write a model file atomically (schema: the module docstring); `meta` fills the descriptive
    keys (``detector``, ``detector_fingerprint``, ``scenes``, ``definition``). Returns the path."""
    path = Path(path)
    unknown = [k for k in meta if k not in TOP_KEYS]
    if unknown:
        raise ValueError(f"unknown model file keys {unknown}")
    data: dict[str, Any] = {"format": FORMAT, "version": VERSION, **pooled.to_json(), "pooling": "per-target" if per_target else "pooled"}
    if per_target:
        data["per_target"] = {name: m.to_json() for name, m in sorted(per_target.items())}
    data.update(meta)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, data, allow_nan=False)
    return path


def file_model_for(model_file: ModelFile | None, scene: AvdScene, target_ids: frozenset[int] | None) -> DetectorModel:
    """A calibrated detector's model for a target (None: pooled): the file's, by instance name."""
    if model_file is None:
        return UNCALIBRATED
    if target_ids is None:
        return model_file.pooled
    return model_file.model_for(scene.instance_names.get(i, str(i)) for i in target_ids)
