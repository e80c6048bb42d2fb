"""Where a synthetic scene is written: a temporary folder beside the final one, renamed into place
at the end (an interrupted run leaves nothing), and the small file writers `make_scene` uses."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from common.errors import PompError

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


def prepare_out(out_dir: Path, force: bool) -> tuple[Path, list[Path]]:
    """The temporary folder beside `out_dir` to write into, and the parent folders created for it
    (outermost first). PompError (one line) if `out_dir` is taken or nothing can be written there."""
    if out_dir.exists():
        if not out_dir.is_dir():
            raise PompError(f"{out_dir}: exists and is not a folder")
        if any(out_dir.iterdir()) and not force:
            raise PompError(f"{out_dir}: folder exists and is not empty (use --force to replace it)")
    created = [p for p in out_dir.parents if not p.exists()][::-1]
    tmp = out_dir.parent / f".{out_dir.name}{PARTIAL_INFIX}{os.getpid()}"
    try:
        for p in created:
            p.mkdir()
        remove_stale_partials(out_dir)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
    except OSError as exc:
        remove_created(created)
        raise os_error(out_dir, exc) from None
    return tmp, created


def remove_created(created: list[Path]) -> None:
    """Remove the parent folders `prepare_out` created, if still empty (innermost first)."""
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


