"""``--detector SPEC`` → a detector (the spec grammar is in the package docstring)."""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

from mapping.avd import AvdScene
from mapping.bundle import sha256_file
from common.config import canonical_json
from common.errors import ConfigError, DataError
from common.json_files import check_regular_file
from pipelines.episode.detectors.base import Detector
from pipelines.episode.detectors.ground_truth import GroundTruthDetector
from pipelines.episode.detectors.model_file import read_model_file
from pipelines.episode.detectors.noisy import NOISE_MODELS, NoisyDetector, PerBoxNoisyDetector
from pipelines.episode.detectors.precomputed import FileDetector, load_detections_file
from pipelines.episode.detectors.torchscript import TorchScriptDetector

DETECTOR_KINDS = ("gt", "noisy", "file", "torchscript")


def _parse_options(text: str, allowed: dict[str, type], kind: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for token in [t for t in text.split(",") if t.strip()]:
        if "=" not in token:
            raise ConfigError(f"detector {kind!r}: option {token!r} is not key=value (keys: {', '.join(allowed)})")
        key, raw = (s.strip() for s in token.split("=", 1))
        if key not in allowed:
            near = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.0)
            raise ConfigError(f"detector {kind!r}: unknown option {key!r}" + (f"; did you mean {near[0]!r}?" if near else ""))
        if key in out:
            raise ConfigError(f"detector {kind!r}: option {key!r} given twice")
        try:
            out[key] = allowed[key](raw)
        except ValueError:
            raise ConfigError(f"detector {kind!r}: option {key}={raw!r} is not a {allowed[key].__name__}") from None
    return out


def _split_path(rest: str, options: tuple[str, ...]) -> tuple[str, str]:
    """``PATH[,k=v,...]`` → (PATH, options text); a comma inside PATH is kept unless k is an option."""
    parts = rest.split(",")
    for i in range(1, len(parts)):
        if parts[i].split("=", 1)[0].strip() in options and "=" in parts[i]:
            return ",".join(parts[:i]), ",".join(parts[i:])
    return rest, ""


def _threshold(value: float) -> float:
    if not math.isfinite(value):
        raise ConfigError(f"detector threshold must be finite, got {value}")
    return value


@dataclass(frozen=True)
class DetectorSpec:
    """A parsed ``--detector`` spec (checked, nothing loaded yet).

    Attributes:
        text: the spec as given (stripped).
        kind: one of `DETECTOR_KINDS`.
        path: the detections file or model (``file``, ``torchscript``), else None.
        options: the parsed options with their defaults filled in.
        model_path: the detector model file (``model=M.json`` of ``file`` and ``torchscript``), else None.
    """

    text: str
    kind: str
    path: Path | None
    options: dict[str, Any]
    model_path: Path | None = None

    @property
    def reads_rgb(self) -> bool:
        """Whether the detector reads the colour frames (a model does; the others read boxes)."""
        return self.kind == "torchscript"

    def fingerprint(self) -> str:
        """What the detections depend on, as a string: the options, and for a file or a model the
        sha256 of its bytes (never its path), so a changed file is a different detector and a
        moved one the same; likewise the sha256 of a model file (``model=M.json``), whose rates
        the episode may act on."""
        opts = {k: v for k, v in sorted(self.options.items()) if k != "device"}  # the device does not change the boxes
        content = file_sha256(self.path) if self.path is not None else None
        out = {"kind": self.kind, "options": opts, "content_sha256": content}
        if self.model_path is not None:  # only then, so the fingerprints of specs without one stay as they were
            out["model_sha256"] = file_sha256(self.model_path)
        return canonical_json(out)


@lru_cache(maxsize=64)
def _sha256_by_stat(path: str, size: int, mtime_ns: int) -> str:
    return sha256_file(path)


def file_sha256(path: Path) -> str:
    """sha256 of a file, computed once per (path, size, mtime) in this process."""
    st = check_regular_file(path, DataError, "file")  # a FIFO would block the hash for ever
    if st is None:
        raise DataError(f"{path}: file not found")
    try:
        return _sha256_by_stat(str(path.resolve()), st.st_size, st.st_mtime_ns)
    except OSError as exc:
        raise DataError(f"{path}: cannot read ({exc.strerror})") from None


def _model_path(opts: dict[str, Any], kind: str) -> Path | None:
    if "model" not in opts:
        return None
    if not opts["model"]:
        raise ConfigError(f"detector {kind!r}: model= needs the path of a detector model file (pomp-data calibrate-detector writes one)")
    return Path(opts["model"])


def parse_detector_spec(spec: str) -> DetectorSpec:
    """Check a ``--detector`` spec's grammar and options (see the package docstring); `ConfigError` if bad."""
    spec = spec.strip()
    kind, _, rest = spec.partition(":")
    if kind == "gt":
        if rest:
            raise ConfigError(f"detector 'gt' takes no options, got {rest!r}")
        return DetectorSpec(spec, kind, None, {})
    if kind == "noisy":
        opts = _parse_options(rest, {"miss": float, "fp": float, "seed": int, "model": str, "declare": float}, "noisy")
        opts = {"miss": opts.get("miss", 0.0), "fp": opts.get("fp", 0.0), "seed": opts.get("seed", 0), "model": opts.get("model", NOISE_MODELS[0]),
                "declare": opts.get("declare", 1.0)}  # fmt: skip
        if not (math.isfinite(opts["declare"]) and 0.0 < opts["declare"] <= 100.0):
            raise ConfigError(f"detector 'noisy': declare={opts['declare']} must lie in (0, 100] (the factor on its declared rates)")
        for key in ("miss", "fp"):
            if not 0.0 <= opts[key] <= 1.0:
                raise ConfigError(f"detector 'noisy': {key}={opts[key]} must lie in [0, 1]")
        if opts["model"] not in NOISE_MODELS:
            near = difflib.get_close_matches(opts["model"], NOISE_MODELS, n=1, cutoff=0.0)
            raise ConfigError(f"detector 'noisy': model={opts['model']!r} is not one of {', '.join(NOISE_MODELS)}" + (f"; did you mean {near[0]!r}?" if near else ""))
        return DetectorSpec(spec, kind, None, opts)
    if kind == "file":
        path, rest_opts = _split_path(rest, ("threshold", "model"))
        if not path:
            raise ConfigError("detector 'file' needs a path: file:PATH[,threshold=T,model=M.json]")
        opts = _parse_options(rest_opts, {"threshold": float, "model": str}, "file")
        return DetectorSpec(spec, kind, Path(path), {"threshold": _threshold(opts.get("threshold", 0.5))}, _model_path(opts, kind))
    if kind == "torchscript":
        path, rest_opts = _split_path(rest, ("threshold", "device", "model"))
        if not path:
            raise ConfigError("detector 'torchscript' needs a path: torchscript:PATH[,threshold=T,device=auto,model=M.json]")
        opts = _parse_options(rest_opts, {"threshold": float, "device": str, "model": str}, "torchscript")
        options = {"threshold": _threshold(opts.get("threshold", 0.5)), "device": opts.get("device", "auto")}
        return DetectorSpec(spec, kind, Path(path), options, _model_path(opts, kind))
    near = difflib.get_close_matches(kind, DETECTOR_KINDS, n=1, cutoff=0.0)
    raise ConfigError(f"unknown detector {spec!r}; kinds: gt, noisy:miss=R,fp=Q,seed=S[,model=counts|per-box,declare=F], file:PATH[,model=M.json], torchscript:PATH[,model=M.json]" + (f" (did you mean {near[0]!r}?)" if near else ""))


def parse_detector(spec: str, scene: AvdScene, cache_dir: str | Path | None = None) -> Detector:
    """The detector a ``--detector`` spec names, for `scene` (see the package docstring).

    `cache_dir` is the root of the TorchScript detections cache (default `default_cache_dir`).
    Raises `ConfigError` for a bad spec, `DataError` for a bad detections file, model or detector
    model file (``model=M.json``, read here: `pipelines.episode.detectors.model_file`).
    """
    d = parse_detector_spec(spec)
    if d.kind == "gt":
        return GroundTruthDetector(scene, d.text)
    if d.kind == "noisy":
        cls = NoisyDetector if d.options["model"] == "counts" else PerBoxNoisyDetector
        return cls(scene, d.options["miss"], d.options["fp"], d.options["seed"], d.text, d.options["declare"])
    model_file = read_model_file(d.model_path) if d.model_path is not None else None
    if d.kind == "file":
        return FileDetector(scene, load_detections_file(d.path, scene), d.options["threshold"], d.text, model_file)
    return TorchScriptDetector(scene, d.path, d.options["threshold"], d.options["device"], cache_dir, d.text, model_file)
