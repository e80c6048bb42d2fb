"""Where a synthetic scene is written: a temporary folder beside the final one, renamed into place
at the end (an interrupted run leaves nothing), and the small file writers `make_scene` uses."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from common.errors import PompError
from common.locks import FolderLock, FolderLockedError
from common.output_dir import OutputError, check_output_dir

#: Infix of the temporary folder a scene is written to, beside its final name.
PARTIAL_INFIX = ".partial-"


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def remove_stale_partials(out_dir: Path) -> None:
    """Delete the temporary folders of writers of `out_dir` that died (killed mid-write)."""
    prefix = f".{out_dir.name}{PARTIAL_INFIX}"
    try:
        entries = list(out_dir.parent.iterdir())
    except OSError:
        return
    for p in entries:
        pid = p.name[len(prefix):]
        if p.name.startswith(prefix) and pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(p, ignore_errors=True)


def os_error(out_dir: Path, exc: OSError) -> PompError:
    where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
    return PompError(f"{out_dir}: cannot write the scene ({exc.strerror or exc}{where})")


def prepare_out(out_dir: Path, force: bool) -> tuple[Path, list[Path], FolderLock]:
    """The temporary folder beside `out_dir` to write into, the folders created for it (outermost
    first: missing parents and `out_dir` itself, created empty so it can be locked), and the lock
    on `out_dir` (one writer at a time; release it when done). PompError (one line) if `out_dir`
    is taken (not empty without `force`; with `force`, anything but a scene folder), lies inside a
    scene or a bundle, is locked by another pomp-make-scene, or nothing can be written there."""
    try:
        check_output_dir(out_dir, "scene", "scene folder")
    except OutputError as exc:
        if not force and "holds files that are not" in str(exc):
            raise PompError(f"{out_dir}: folder exists and is not empty (use --force to replace it)") from None
        raise PompError(str(exc)) from None
    created: list[Path] = []
    tmp = out_dir.parent / f".{out_dir.name}{PARTIAL_INFIX}{os.getpid()}"
    try:
        for p in [p for p in (out_dir, *out_dir.parents) if not p.exists()][::-1]:
            p.mkdir(exist_ok=True)
            created.append(p)
        lock = FolderLock(out_dir, "pomp-make-scene", "scene folder")
    except FolderLockedError as exc:
        remove_created(created)
        raise PompError(str(exc)) from None
    except OSError as exc:
        remove_created(created)
        raise os_error(out_dir, exc) from None
    try:
        if any(out_dir.iterdir()) and not force:  # again, now that no other writer can change it
            raise PompError(f"{out_dir}: folder exists and is not empty (use --force to replace it)")
        remove_stale_partials(out_dir)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    except BaseException as exc:
        lock.release()
        remove_created(created)
        if isinstance(exc, OSError):
            raise os_error(out_dir, exc) from None
        raise
    return tmp, created, lock


def remove_created(created: list[Path]) -> None:
    """Remove the folders `prepare_out` created, if still empty (innermost first)."""
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            break


def finish_out(tmp: Path, out_dir: Path) -> None:
    """Rename `tmp` onto `out_dir`; a replaced `out_dir` is moved aside first and deleted after."""
    old = None
    if out_dir.exists():
        old = out_dir.parent / f".{out_dir.name}.old-{os.getpid()}"
        os.replace(out_dir, old)
    try:
        os.replace(tmp, out_dir)
    except BaseException:
        if old is not None:
            os.replace(old, out_dir)  # put the replaced scene back
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def imwrite(path: Path, image: np.ndarray, params: list[int] | None = None) -> None:
    """cv2.imwrite, raising OSError where OpenCV only returns False (disk full, unwritable)."""
    import cv2

    if not cv2.imwrite(str(path), image, params or []):
        raise OSError(f"OpenCV could not write {path}")


def dump_json(path: Path, data: object) -> None:
    """Indented, key-sorted JSON with a final newline (the ground-truth and AVDB files)."""
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")


