"""What an episode's outcome depends on, as one hash: its provenance key.

A stored episode row is reused only when its provenance key equals the one its spec has now. The key
hashes the *content* that produced the outcome, never a path or a name:

- the map bundle's content (`bundle_content`): the schema version, the source, the sha256 of every
  file an episode reads (``posegraph.npz``, ``cameras.npz``, ``grid.npz``, ``visibility.npz``), and
  the inputs the bundle was built from (the scene's metadata files' hashes, which also fix the
  ground-truth boxes, the frames' fingerprint for an ``rgbd`` bundle, and the content of the depth
  frames docking reads, as recorded in the manifest's ``scene.frames``, which `load_bundle` checks
  against the scene folder: `mapping.scene_files`);
- the colour frames' recorded content where the detector reads them (``torchscript:``);
- the detector's content (`pipelines.episode.detectors.parse.DetectorSpec.fingerprint`: options,
  and the sha256 of a detections file or model, not their paths);
- the scene's benchmark files (``AVDB/*.json``, `pipelines.avdb.files.benchmark_file_hashes`: the
  success set and shortest path lengths come from them);
- the method's code (`method_code`: the sha256 of the module that registers it and of the modules
  of its own package that it imports; the shared planning and docking code is `RESULTS_VERSION`'s);
  for an outside policy (`pipelines.methods.outside`) also the sha256 of its agent's module file
  (``method_source``);
- the target, start image, method, move budget and seed;
- the resolved configs (planner, success-set rule, docking, evidence), so ``--set`` of a default value is the
  same episode and a changed default is not;
- `RESULTS_VERSION`, bumped whenever the toolkit's code changes an episode's outcome for the same
  inputs on purpose.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

from mapping.avd_files import DEPTH_DIR, RGB_DIR
from mapping.bundle import FILES, read_manifest
from mapping.scene_files import FRAMES_KEY, frames_digest
from common.config import canonical_json, to_dict
from common.errors import BundleError
from pipelines.avdb.files import benchmark_file_hashes
from pipelines.episode.detectors.parse import parse_detector_spec
from pipelines.episode.registry import method as registered_method
from pipelines.episode.settings import EpisodeSettings
from pipelines.episode.spec import EpisodeSpec

#: Version of the episode semantics: bump it when a code change alters outcomes for the same inputs
#: (2: the evidence rule, issue 21: a noisy detector's model in the planner, revisits that observe
#: nothing new in its simulations).
RESULTS_VERSION = 2
#: The bundle files an episode reads.
EPISODE_FILES = (FILES["posegraph"], FILES["cameras"], FILES["grid"], FILES["visibility"])
#: The stages whose inputs an episode depends on beyond the files (scene metadata, depth frames).
INPUT_STAGES = ("ingest", "reconstruct")


def bundle_content(manifest: dict[str, Any]) -> dict[str, Any]:
    """The parts of a complete bundle's manifest an episode's outcome depends on."""
    stages = manifest.get("stages", {})
    outputs = {}
    for record in stages.values():
        for name, rec in (record.get("outputs") or {}).items():
            if name in EPISODE_FILES:
                outputs[name] = rec.get("sha256")
    return {
        "schema_version": manifest.get("schema_version"),
        "source": manifest.get("source"),
        "outputs": outputs,
        "inputs": {name: stages[name].get("inputs") for name in INPUT_STAGES if name in stages},
        "visibility_config": stages.get("visibility", {}).get("config_hash"),
        "depth_frames": frames_digest((manifest.get("scene") or {}).get(FRAMES_KEY), DEPTH_DIR),
    }


@lru_cache(maxsize=32)
def _bundle_record(manifest_path: str, size: int, mtime_ns: int) -> tuple[str, str | None, str]:
    manifest = read_manifest(Path(manifest_path).parent)
    if manifest is None:
        raise BundleError(f"{Path(manifest_path).parent}: not a map bundle (no manifest.json)")
    scene = manifest.get("scene") or {}
    content = hashlib.sha256(canonical_json(bundle_content(manifest)).encode()).hexdigest()
    return content, frames_digest(scene.get(FRAMES_KEY), RGB_DIR), str(scene.get("dir", ""))


def bundle_record(bundle_dir: str | Path) -> tuple[str, str | None, str]:
    """(sha256 of `bundle_content`, the recorded colour frames' digest or None, the scene folder)
    of a bundle, read once per manifest version in this process."""
    path = Path(bundle_dir).resolve() / "manifest.json"
    try:
        st = path.stat()
    except OSError:
        raise BundleError(f"{Path(bundle_dir)}: not a map bundle (no manifest.json)") from None
    return _bundle_record(str(path), st.st_size, st.st_mtime_ns)


def bundle_hash(bundle_dir: str | Path) -> str:
    """sha256 of `bundle_content` of a bundle (read once per manifest version in this process)."""
    return bundle_record(bundle_dir)[0]


def _imported_modules(tree: ast.AST, module: str) -> set[str]:
    """Absolute names a module's imports name (``from P import m`` also as ``P.m``)."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = importlib.util.resolve_name("." * node.level + base, module.rpartition(".")[0] or module)
            out |= {base} | {f"{base}.{a.name}" for a in node.names}
    return out


def _module_file(name: str) -> Path | None:
    mod = sys.modules.get(name)
    origin = getattr(mod, "__file__", None) if mod is not None else None
    if origin is None:
        try:
            spec = importlib.util.find_spec(name)
        except (ImportError, ValueError):
            return None
        origin = spec.origin if spec is not None else None
    return Path(origin) if origin and Path(origin).is_file() else None


@lru_cache(maxsize=64)
def method_code(name: str) -> str:
    """sha256 of a method's code, `method_code_files` as canonical JSON."""
    return hashlib.sha256(canonical_json(method_code_files(name)).encode()).hexdigest()


def method_code_files(name: str) -> dict[str, str]:
    """``{module: sha256 of its source}`` of a method's code: the module that registers it and
    every module of that module's package it imports, transitively (for the built-ins,
    `pipelines.methods` and the evidence rule they share, `pipelines.evidence`; for a plug-in, its
    own package; a top-level plug-in module alone)."""
    top = registered_method(name).make_policy.__module__
    package = top.rpartition(".")[0]
    packages = (package, "pipelines.evidence") if package == "pipelines.methods" else (package,)
    files: dict[str, str] = {}
    todo = [top]
    while todo:
        mod = todo.pop()
        path = _module_file(mod)
        if mod in files or path is None:
            continue
        data = path.read_bytes()
        files[mod] = hashlib.sha256(data).hexdigest()
        if package:
            todo += sorted(m for m in _imported_modules(ast.parse(data), mod) if m.startswith(tuple(p + "." for p in packages)))
    return dict(sorted(files.items()))


@lru_cache(maxsize=64)
def resolved_configs(settings: EpisodeSettings) -> dict[str, Any]:
    """The episode's resolved configs as plain data."""
    return {"planner": to_dict(settings.planner), "success_rule": to_dict(settings.success_rule), "docking": to_dict(settings.docking),
            "evidence": to_dict(settings.evidence)}


def provenance(spec: EpisodeSpec) -> dict[str, Any]:
    """Everything `provenance_key` hashes, as plain data (see the module docstring)."""
    source = registered_method(spec.method).source  # an outside policy's agent module; None for the others
    bundle, rgb_frames, scene_dir = bundle_record(spec.bundle_dir)
    detector = parse_detector_spec(spec.detector)
    return ({"method_source": source} if source else {}) | {
        "results_version": RESULTS_VERSION,
        "bundle": bundle,
        "rgb_frames": rgb_frames if detector.reads_rgb else None,
        "benchmark_files": benchmark_file_hashes(scene_dir),
        "method_code": method_code(spec.method),
        "detector": detector.fingerprint(),
        "target": spec.target,
        "start_image": spec.start_image,
        "method": spec.method,
        "max_steps": spec.max_steps,
        "seed": spec.seed,
        "config": resolved_configs(spec.settings),
    }


def provenance_key(spec: EpisodeSpec) -> str:
    """sha256 (16 hex digits) of the episode's `provenance`."""
    return hashlib.sha256(canonical_json(provenance(spec)).encode()).hexdigest()[:16]


class ContentProvenance:
    """What `pipelines.evaluation.evaluate` asks of provenance: check the inputs, key the episodes.

    `check` reads every (detector, scene) pair of an evaluation once in this process, so a bad
    detector spec, detections file or model fails before anything is written; `key` is
    `provenance_key`.
    """

    def check(self, specs: "list[EpisodeSpec]") -> None:
        from pipelines.episode.context import bundle_and_scene, cached_detector

        for detector, bundle_dir in sorted({(s.detector, s.bundle_dir) for s in specs}):
            bundle, _ = bundle_and_scene(bundle_dir)
            cached_detector(detector, str(Path(bundle.scene_dir).resolve()))

    def key(self, spec: EpisodeSpec) -> str:
        return provenance_key(spec)
