"""A report directory holds one experiment, is used by one `pomp-eval` at a time, and is never
emptied without being asked.

- **One experiment.** ``config.json`` records the experiment's settings (protocol, methods,
  detector spec, sweep, episode count, seed, bundles, the resolved `EvalConfig`). A run whose
  settings differ is refused with a one-line error naming the first difference; ``restart=True``
  (``pomp-eval --restart``) removes the earlier experiment's outputs (`OUTPUTS`, nothing else)
  first. Changed *content* under the same settings (a rebuilt bundle, an edited detections file) is
  not another experiment: its rows are stale and re-run (`pipelines.evaluation.episode_store`).
- **Its own folder.** A scene folder, a map bundle, a run folder, a folder inside a scene or a
  bundle, or one of unrelated files is refused (`common.output_dir.check_output_dir`): ``--restart``
  never overwrites a bundle's ``config.json``. An output name that exists but is not a regular
  file (``episodes.csv`` as a directory) is a one-line error before anything runs.
- **One run at a time.** The folder's lock (`common.locks.FolderLock`) is held for the whole run;
  a second run fails at once. The kernel drops the lock when its holder dies, so a lock left by a
  killed run is taken over without any clean-up.
- **Nothing half-made.** A folder the run created is removed again if the run fails before
  finishing any episode. A write that fails (disk full, a file-size limit) is a one-line error;
  the finished rows stay, and the same command resumes.
"""

from __future__ import annotations

import contextlib
import shutil
import stat
from pathlib import Path
from typing import Any, Iterator

from common.atomic import atomic_write_json, remove_stale_temporaries
from common.errors import DataError, PompError
from common.json_files import read_json_object
from common.locks import FolderLock
from common.output_dir import check_output_dir, holds_nothing, make_output_dir, os_reason

#: The lock file earlier versions kept in a report folder (the lock is now the folder's own).
LOCK = ".pomp-eval.lock"
CONFIG = "config.json"
#: Everything a run writes into a report directory (``--restart`` removes these, nothing else),
#: and the folder of its AOS path files.
OUTPUTS = ("episodes.csv", "results.json", "table.md", "sweep.csv", "sweep.png", "eval.rrd", CONFIG)
AOS_DIR = "aos"


class ReportDirError(PompError):
    """The report directory cannot be used for this run."""


def first_difference(old: Any, new: Any, path: str = "") -> str | None:
    """Dotted key and both values of the first place two JSON values differ, None if equal."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in sorted(set(old) | set(new)):
            here = f"{path}.{key}" if path else str(key)
            if key not in old or key not in new:
                return f"{here}: {old.get(key, '(absent)')!r} there, {new.get(key, '(absent)')!r} asked"
            found = first_difference(old[key], new[key], here)
            if found:
                return found
        return None
    if old != new:
        return f"{path}: {old!r} there, {new!r} asked"
    return None


def read_experiment(report_dir: Path) -> dict[str, Any] | None:
    """The settings recorded in ``config.json`` (an older version's config block resolved into
    today's tree: `pipelines.evaluation.config.upgrade_recorded_config`), None if there is none."""
    from pipelines.evaluation.config import upgrade_recorded_config

    old = read_json_object(report_dir / CONFIG, DataError, "the report's settings")
    if old is not None and isinstance(old.get("config"), dict):
        old = {**old, "config": upgrade_recorded_config(old["config"])}
    return old


def _check_outputs_are_files(report_dir: Path) -> None:
    """ReportDirError for an output name that exists but is no regular file (a directory, a FIFO)."""
    for name in OUTPUTS:
        p = report_dir / name
        try:
            st = p.lstat()
        except FileNotFoundError:
            continue
        except OSError as exc:
            raise ReportDirError(f"{p}: cannot read the report directory ({os_reason(exc)})") from None
        if not stat.S_ISREG(st.st_mode):
            raise ReportDirError(f"{p}: is not a regular file; remove it or choose another -o")


def _remove_outputs(report_dir: Path) -> None:
    for name in OUTPUTS:
        with contextlib.suppress(FileNotFoundError):
            (report_dir / name).unlink()
    aos = report_dir / AOS_DIR
    if aos.is_dir():
        for p in aos.glob("*.json"):
            p.unlink()
        with contextlib.suppress(OSError):
            aos.rmdir()
    remove_stale_temporaries(report_dir)


@contextlib.contextmanager
def open_report_dir(report_dir: str | Path, experiment: dict[str, Any], restart: bool = False) -> Iterator[Path]:
    """Take the report directory for `experiment` (see the module docstring); yields its path.

    ``config.json`` is written once the directory is locked and known to hold no other
    experiment. On an error inside the block, a directory this call created and the run left
    holding nothing but its settings is removed again; an OSError (disk full) becomes one line.
    """
    out = Path(report_dir)
    check_output_dir(out, "report", "report directory")
    created = make_output_dir(out, "report directory")
    try:
        lock = FolderLock(out, "pomp-eval", "report directory")
    except BaseException:
        if created:
            shutil.rmtree(created[0], ignore_errors=True)
        raise
    try:
        check_output_dir(out, "report", "report directory")  # again, now that no other writer can change it
        _check_outputs_are_files(out)
        old = read_experiment(out)
        if old is not None and not restart:
            diff = first_difference(old, experiment)
            if diff:
                raise ReportDirError(f"{out}: holds another experiment ({diff}); pass --restart to discard its results, or choose another -o")
        if restart:
            _remove_outputs(out)
        atomic_write_json(out / CONFIG, experiment)
        yield out
    except BaseException as exc:
        if created and holds_nothing(out, ignore=(LOCK, CONFIG)):
            shutil.rmtree(created[0], ignore_errors=True)
        if isinstance(exc, OSError):
            where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
            raise ReportDirError(f"{out}: cannot write to the report directory ({os_reason(exc)}{where}); "
                                 "the finished episodes are kept: run the same command again to resume") from None
        raise
    finally:
        lock.release()
