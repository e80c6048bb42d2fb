"""Output directories of the commands: created on demand, a one-line error when they cannot be,
removed again when the command that created them fails before writing anything there, and never
a folder that belongs to something else.

- **A new or own folder** (`check_output_dir`): a command writes into a folder that does not exist
  yet, an empty one, or one that already holds its own kind of output (a run folder for
  ``pomp-run``, a report folder for ``pomp-eval``). A scene folder, a map bundle, another command's
  output folder, a folder inside a scene or a bundle (``jpg_rgb/``, ``AVDB/``), and a folder of
  unrelated files are refused with a one-line error: a run or a report written there would mix
  with, or overwrite, files that are not its own (``config.json`` of a bundle, say). The kinds are
  told apart by the files each command writes (`folder_kind`).
- **Names from data files** never form a path as they are: `safe_component` turns an instance
  name, a scene name or a method name into one harmless path component.
"""

from __future__ import annotations

import contextlib
import hashlib
import shutil
from pathlib import Path
from typing import Iterator

from common.atomic import TMP_PREFIX
from common.errors import PompError


class OutputError(PompError):
    """An output path cannot be written (not a directory, read-only, no permission, ...)."""


def os_reason(exc: OSError) -> str:
    """The short reason of an OSError (``Permission denied``, ``Read-only file system``, ...)."""
    return exc.strerror or type(exc).__name__


# ---------------------------------------------------------------------------------------------
# What a folder is.

#: The files that mark each kind of folder, in the order the kinds are tested.
KIND_MARKERS: dict[str, tuple[str, ...]] = {
    "bundle": ("manifest.json",),
    "scene": ("annotations.json", "image_structs.mat", "jpg_rgb", "high_res_depth"),
    "run": ("episode.json", "metrics.json", "trajectory.png", "run.rrd"),
    "report": ("episodes.csv", "results.json", "table.md", ".pomp-eval.lock", "config.json"),
}
#: How each kind is named in messages.
KIND_NAMES = {"bundle": "a map bundle", "scene": "an AVD scene folder", "run": "a pomp-run run folder", "report": "a pomp-eval report folder"}
#: Kinds whose inside no command writes into (their files are inputs of other commands).
INPUT_KINDS = ("scene", "bundle")


def folder_kind(path: str | Path) -> str | None:
    """``"bundle"``, ``"scene"``, ``"run"``, ``"report"`` or None: what the folder `path` holds,
    told by the files each kind has (`KIND_MARKERS`)."""
    p = Path(path)
    for kind, markers in KIND_MARKERS.items():
        if any((p / m).exists() for m in markers):
            return kind
    return None


def _entries(path: Path) -> list[str]:
    """Names in `path` that are not temporaries of an interrupted writer."""
    return sorted(e.name for e in path.iterdir() if not e.name.startswith(TMP_PREFIX))


def check_output_dir(path: str | Path, own: str, what: str = "output directory") -> None:
    """`OutputError` (one line) unless `path` is a folder a command whose outputs are of kind
    `own` may write into: a path that does not exist yet, an empty folder, or a folder of kind
    `own` (see the module docstring). A file, a folder inside a scene or a bundle, another kind of
    folder and a folder holding unrelated files are refused."""
    d = Path(path)
    try:
        resolved = d.resolve()
        if d.exists() and not d.is_dir():
            raise OutputError(f"{d}: exists and is not a directory; choose another -o")
        for parent in resolved.parents:
            kind = folder_kind(parent)
            if kind in INPUT_KINDS:
                raise OutputError(f"{d}: lies inside {KIND_NAMES[kind]} ({parent}); choose a folder outside it")
        if not d.is_dir():
            return
        kind = folder_kind(d)
        if kind is not None and kind != own:
            raise OutputError(f"{d}: is {KIND_NAMES[kind]}, not {KIND_NAMES[own]}; choose another -o")
        names = _entries(d)
    except OSError as exc:
        raise OutputError(f"{d}: cannot use the {what} ({os_reason(exc)})") from None
    if kind is None and names:
        shown = ", ".join(repr(n) for n in names[:3]) + (", ..." if len(names) > 3 else "")
        raise OutputError(f"{d}: holds files that are not {KIND_NAMES[own]}'s ({shown}); choose a new or empty folder")


def safe_component(text: str, max_chars: int = 80) -> str:
    """`text` (a name from a data file or the command line) as one harmless path component.

    Characters other than letters, digits and ``. _ + -`` (a ``/``, ``\\``, NUL, spaces, control
    characters) become ``_``; leading dots are dropped (no ``.``, ``..`` or hidden name); an empty
    result is ``_``; a name longer than `max_chars` is cut and ends in 8 hex digits of its sha256
    (distinct long names stay distinct, and no component reaches the file system's 255-byte limit).
    """
    s = "".join(c if (c.isalnum() and c.isascii()) or c in "._+-" else "_" for c in text).lstrip(".") or "_"
    if len(s) > max_chars:
        s = s[: max_chars - 9] + "-" + hashlib.sha256(text.encode("utf-8", "surrogatepass")).hexdigest()[:8]
    return s


# ---------------------------------------------------------------------------------------------
# Creating and cleaning up.


def make_output_dir(path: str | Path, what: str = "output directory") -> list[Path]:
    """Create `path` (and parents) if needed; the folders this call created, outermost first.
    `OutputError` if it is a file or cannot be created (no permission, read-only, name too long);
    then the folders it did create are removed again."""
    d = Path(path)
    made: list[Path] = []
    try:
        if d.exists() and not d.is_dir():
            raise OutputError(f"{d}: exists and is not a directory; choose another -o")
        for p in [p for p in (d, *d.parents) if not p.exists()][::-1]:
            p.mkdir(exist_ok=True)
            made.append(p)
    except OSError as exc:
        for p in reversed(made):
            with contextlib.suppress(OSError):
                p.rmdir()
        raise OutputError(f"{d}: cannot create the {what} ({os_reason(exc)})") from None
    return made


def holds_nothing(path: Path, ignore: tuple[str, ...] = ()) -> bool:
    """Whether a directory holds only temporaries and the names in `ignore` (a file: False)."""
    if not path.is_dir():
        return False
    return all(p.name in ignore or p.name.startswith(TMP_PREFIX) for p in path.iterdir())


@contextlib.contextmanager
def output_dir(path: str | Path, what: str = "output directory") -> Iterator[Path]:
    """`make_output_dir`, and on an error inside the block remove the folders this call created
    if they hold nothing but temporaries (nothing half-made is left behind)."""
    d = Path(path)
    created = make_output_dir(d, what)
    try:
        yield d
    except BaseException:
        if created and holds_nothing(d):
            shutil.rmtree(created[0], ignore_errors=True)
        raise
