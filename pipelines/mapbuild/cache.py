"""The stage cache of `pomp-build-map`: the bundle's ``manifest.json`` as a record of which stages
are done, with what config, from which inputs, giving which outputs.

A stage's record is ``{status, config, config_hash, inputs, outputs, seconds, info}``: ``config``
is the resolved config data the stage ran with and ``config_hash`` its canonical-JSON sha256;
``inputs`` maps each input's name to a sha256 (a string input is taken as already hashed, any
other value is hashed as canonical JSON); ``outputs`` maps each file the stage wrote to its
``{sha256, bytes}``. A stage is skipped when its record is complete with the same config hash and
input hashes and its outputs still match on disk; ``force`` reruns every stage. Before a stage
rewrites its outputs its record is dropped and the manifest marked incomplete (and saved), so a
build killed mid-stage leaves a bundle `load_bundle` refuses, and the next run redoes only that
stage onwards. The manifest is always written whole and atomically.

Nothing is written until something changes: the bundle directory is created, and the manifest
saved, only when a stage must run or a record must go; `finish` writes the final manifest only
when it differs from the one on disk. A rebuild of an up-to-date bundle therefore writes nothing
(it works on a read-only mount). A directory this build created is removed again by `abandon`
when the build fails before any stage completed. A write that fails (read-only, no permission,
not a directory, disk full) is a one-line `BundleError`.

One build at a time: the bundle directory's lock (`common.locks.FolderLock`, which writes nothing)
is taken by `prepare` when the directory exists, else as soon as the build creates it, and held
until `release`; a second build of the same directory fails at once.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Protocol, TypeVar

from common.atomic import TMP_PREFIX, atomic_write_json, atomic_write_text, remove_stale_temporaries
from common.locks import FolderLock, FolderLockedError
from common.output_dir import OutputError, check_output_dir
from mapping.bundle import MANIFEST, check_schema, file_record, output_matches, read_manifest
from common.config import canonical_json, config_hash
from common.errors import BundleError


@dataclasses.dataclass
class StageResult:
    """What one stage did in one build."""

    name: str
    skipped: bool
    seconds: float
    """Wall time of the stage's run (0 when skipped), plus any time the orchestrator charges to it."""


@dataclasses.dataclass(frozen=True)
class StageKey:
    """What a stage's cached record is keyed by."""

    config: dict[str, Any]
    """The resolved config data recorded in the manifest; its canonical-JSON hash keys the stage."""
    inputs: dict[str, Any]
    """Input name → sha256 (a str is taken as a hash already; anything else is hashed as canonical JSON)."""


C = TypeVar("C", contravariant=True)
I = TypeVar("I", contravariant=True)


class Stage(Protocol[C, I]):
    """What a stage module of `pipelines.mapbuild` provides (`ingest`, `reconstruct`, ...)."""

    NAME: str
    """The stage's key in the manifest's ``stages``."""
    OUTPUTS: tuple[str, ...]
    """The files it writes, by name inside the bundle."""

    def cache_key(self, config: C, inputs: I) -> StageKey:
        """The config record and input hashes the stage's record is keyed by."""

    def run(self, config: C, inputs: I, out_dir: Path) -> dict[str, Any]:
        """Write `OUTPUTS` into `out_dir`, each atomically; the stage's info (JSON-able)."""


def _input_hashes(key: StageKey) -> dict[str, str]:
    """A stage key's inputs as recorded: hashes as given, anything else the sha256 of its canonical JSON."""
    return {k: (v if isinstance(v, str) else _sha_text(canonical_json(v))) for k, v in key.inputs.items()}


def _sha_text(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


#: Stages a rerun redoes in about a second: a failed build that completed only these leaves no bundle.
QUICK_STAGES = frozenset({"ingest"})


def _os_reason(exc: OSError) -> str:
    """An OSError in a few words: its message and the file it names."""
    where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or exc}{where}"


def _same_scene(old: dict[str, Any], header: dict[str, Any], d: Path) -> None:
    """BundleError if the bundle in `d` was built from another scene than `header` describes."""
    o, n = old.get("scene") or {}, header.get("scene") or {}
    if (o.get("name"), o.get("dir")) != (n.get("name"), n.get("dir")):
        raise BundleError(
            f"{d}: holds the bundle of scene {o.get('name')!r} ({o.get('dir')}), not of {n.get('name')!r} ({n.get('dir')}); "
            "choose another -o, or pass --force to replace it"
        )


def _plain(data: Any) -> str:
    """`data` as canonical JSON text (tuples as lists, NaN as NaN), to compare manifests by content."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"))


def _without_file_stats(manifest: dict[str, Any], frames_known: bool = True) -> dict[str, Any]:
    """`manifest` less the scene files' sizes and mtimes (the frames' hashes stay, unless the other
    manifest of the comparison predates them: not `frames_known`)."""
    scene = {k: v for k, v in (manifest.get("scene") or {}).items() if k not in ("files", "frames")}
    if frames_known:
        scene["frames"] = {n: r.get("sha256") for n, r in ((manifest.get("scene") or {}).get("frames") or {}).items() if isinstance(r, dict)}
    return {**manifest, "scene": scene}


class StageCache:
    """The manifest of one bundle directory while a build runs, and the stages' results so far."""

    def __init__(self, bundle_dir: Path, force: bool) -> None:
        self.dir = bundle_dir
        self.force = force
        self.results: list[StageResult] = []
        self.manifest: dict[str, Any] = {}
        self.on_disk: str | None = None
        """The manifest the directory holds, as `_plain` text (read by `prepare`, then as last saved)."""
        self.created: list[Path] = []
        """Directories this build created, outermost first."""
        self.wrote = False
        """Whether this build wrote (or removed) anything in the bundle directory."""
        self.lock: FolderLock | None = None

    def _take_lock(self) -> None:
        try:
            self.lock = FolderLock(self.dir, "pomp-build-map", "bundle directory")
        except FolderLockedError as exc:
            raise BundleError(str(exc)) from None

    def release(self) -> None:
        """Give the bundle directory's lock back (at the end of the build, whatever happened)."""
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    def prepare(self, header: dict[str, Any]) -> None:
        """Read the bundle directory's manifest, if any, and start this build's: `header` plus the
        stage records of the previous build (none with ``force``). Writes nothing. Refuses a path
        that is not a directory, a directory that is not a bundle, and (unless ``force``) a bundle
        of another schema version or of another scene."""
        d = self.dir
        try:
            check_output_dir(d, "bundle", "bundle directory")  # not inside a scene or a bundle, not another command's folder
        except OutputError as exc:
            raise BundleError(str(exc)) from None
        try:
            if d.is_dir():
                self._take_lock()
            entries = list(d.iterdir()) if d.is_dir() else []
        except OSError as exc:  # a name too long, no permission to look
            raise BundleError(f"{d}: cannot read the bundle directory ({_os_reason(exc)})") from None
        old = read_manifest(d) if d.is_dir() else None
        if old is None and any(not p.name.startswith(TMP_PREFIX) for p in entries):
            raise BundleError(f"{d}: directory exists and is not a map bundle (no {MANIFEST}); choose another -o")
        if old is not None and not self.force:
            check_schema(old, d)
            _same_scene(old, header, d)
        self.on_disk = None if old is None else _plain(old)
        if d.is_dir():
            remove_stale_temporaries(d)  # left by an interrupted build
        stages = {} if (self.force or old is None) else dict(old.get("stages", {}))
        self.manifest = {**header, "complete": False, "stages": stages}

    def _ensure_dir(self) -> None:
        if self.lock is not None:
            return
        try:
            missing = [p for p in (self.dir, *self.dir.parents) if not p.exists()][::-1]
            for p in missing:
                p.mkdir(exist_ok=True)  # another build may be creating it too: the lock decides
                self.created.append(p)
        except OSError as exc:
            raise BundleError(f"{self.dir}: cannot create the bundle directory ({_os_reason(exc)})") from None
        self._take_lock()
        if self.on_disk is None and read_manifest(self.dir) is not None:
            raise BundleError(f"{self.dir}: another pomp-build-map wrote a bundle here while this one ran; run the build again")

    def save(self) -> None:
        """Write the manifest (creating the directory if need be)."""
        self._ensure_dir()
        try:
            atomic_write_json(self.dir / MANIFEST, self.manifest, sort_keys=True)
        except OSError as exc:
            raise BundleError(f"{self.dir}: cannot write {MANIFEST} ({_os_reason(exc)})") from None
        self.on_disk = _plain(self.manifest)
        self.wrote = True

    def write_file(self, name: str, text: str) -> None:
        """Write `text` to `name` in the bundle (atomically) unless it already holds exactly that."""
        path = self.dir / name
        with contextlib.suppress(OSError, UnicodeDecodeError):
            if path.read_text(encoding="utf-8") == text:
                return
        self._ensure_dir()
        try:
            atomic_write_text(path, text)
        except OSError as exc:
            raise BundleError(f"{self.dir}: cannot write {name} ({_os_reason(exc)})") from None
        self.wrote = True

    def finish(self) -> None:
        """Mark the manifest complete and save it, unless the directory already holds exactly it.
        When only the scene files' sizes/mtimes differ (a touched scene, a bundle from before they
        were recorded, or from before the frames were) and the manifest cannot be written, it is
        left as it is: the bundle is up to date, and `load_bundle` hashes the files whose
        fingerprint it does not know."""
        self.manifest["complete"] = True
        if self.on_disk == _plain(self.manifest):
            return
        try:
            self.save()
        except BundleError:
            if self.on_disk is None:
                raise
            old = json.loads(self.on_disk)
            known = isinstance((old.get("scene") or {}).get("frames"), dict)
            if _plain(_without_file_stats(old, known)) != _plain(_without_file_stats(self.manifest, known)):
                raise

    def abandon(self) -> None:
        """After a failed build: remove the directories it created unless a stage worth keeping
        completed in them (one not in `QUICK_STAGES`); such a bundle stays, for a rerun to finish."""
        done = {n for n, r in self.manifest.get("stages", {}).items() if isinstance(r, dict) and r.get("status") == "complete"}
        if not self.created or done - QUICK_STAGES:
            return
        shutil.rmtree(self.created[0], ignore_errors=True)
        self.created = []

    def run(self, stage: Stage[C, I], config: C, inputs: I) -> dict[str, Any]:
        """The record of `stage`: the cached one if still valid, else run the stage (which writes its
        outputs atomically into the bundle and returns its info) and record it."""
        name, outputs, key = stage.NAME, stage.OUTPUTS, stage.cache_key(config, inputs)
        h, in_hashes = config_hash(key.config), _input_hashes(key)
        old = self.manifest["stages"].get(name)
        if self._current(stage, h, in_hashes):
            self.results.append(StageResult(name, True, 0.0))
            return old
        self.manifest["stages"].pop(name, None)
        self.manifest["complete"] = False
        self.save()
        t0 = time.perf_counter()
        try:
            info = stage.run(config, inputs, self.dir)
        except OSError as exc:
            raise BundleError(f"{self.dir}: stage {name!r} failed ({_os_reason(exc)})") from None
        seconds = time.perf_counter() - t0
        record = {
            "status": "complete",
            "config": key.config,
            "config_hash": h,
            "inputs": in_hashes,
            "outputs": {o: file_record(self.dir / o) for o in outputs},
            "seconds": round(seconds, 4),
            "info": info,
        }
        self.manifest["stages"][name] = record
        self.save()
        self.results.append(StageResult(name, False, seconds))
        return record

    def is_current(self, stage: Stage[C, I], config: C, inputs: I) -> bool:
        """Whether `run` would reuse `stage`'s recorded outputs rather than run it."""
        key = stage.cache_key(config, inputs)
        return self._current(stage, config_hash(key.config), _input_hashes(key))

    def _current(self, stage: Stage[Any, Any], config_sha: str, in_hashes: dict[str, str]) -> bool:
        old = self.manifest["stages"].get(stage.NAME)
        return (
            not self.force
            and isinstance(old, dict)
            and old.get("status") == "complete"
            and old.get("config_hash") == config_sha
            and old.get("inputs") == in_hashes
            and set(old.get("outputs", {})) == set(stage.OUTPUTS)
            and all(output_matches(self.dir, o, old["outputs"][o]) for o in stage.OUTPUTS)
        )

    def drop(self, stage: Stage[Any, Any]) -> None:
        """Remove a stage that does not apply to this build, and its files."""
        if stage.NAME in self.manifest["stages"]:
            self.manifest["stages"].pop(stage.NAME)
            self.save()
        for f in stage.OUTPUTS:
            if (self.dir / f).exists():
                try:
                    (self.dir / f).unlink()
                except OSError as exc:
                    raise BundleError(f"{self.dir}: cannot remove {f} ({_os_reason(exc)})") from None
                self.wrote = True

    def output_sha(self, file_name: str) -> str:
        """The recorded sha256 of `file_name`, an output of a stage already run or skipped in this build."""
        for record in self.manifest["stages"].values():
            if file_name in record.get("outputs", {}):
                return record["outputs"][file_name]["sha256"]
        raise KeyError(f"{file_name}: no stage of this build recorded it")
