"""``episodes.csv`` of a report directory: the finished episodes, one row each.

Each row carries two keys: ``key`` names the episode (`EpisodeSpec.key`: scene, target, start,
method, detector spec, seed, budget, overrides) and ``provenance`` hashes the content that produced
its outcome (`pipelines.episode.provenance`). A row is reused only when both match what the
evaluation plans now; a row whose episode is planned but whose provenance differs is *stale* (its
bundle, detector file or model, or resolved config changed) and is run again.

Resume: each finished episode is appended as one line, flushed and fsynced, so a kill leaves at
most one torn last line, which the next run detects and drops. At the end the file is rewritten
atomically in the evaluation's order, so it depends on the inputs only, not on the executor or on
the order episodes finished — except the wall-clock columns (`TIMING_COLUMNS`), which are
measurements.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from common.atomic import atomic_write_text
from common.errors import DataError
from pipelines.avdb.metrics import EpisodeMetrics
from pipelines.episode.spec import EpisodeResult, EpisodeSpec

#: The measured columns: every column whose name ends in ``_seconds``, and only those.
TIMING_COLUMNS = ("planning_step_seconds", "wall_seconds")


def _columns() -> list[str]:
    dummy = EpisodeResult(EpisodeSpec("b", "t", "s"), EpisodeMetrics(False, False, 0, 0, 0, 0.0, -1, 0.0), 0.0, "")
    keys = list(dummy.row())
    return ["scene", "key", "provenance", *keys[1:]]


COLUMNS = _columns()


def _csv_line(row: dict[str, Any]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([row[c] for c in COLUMNS])
    return buf.getvalue()


def result_row(result: EpisodeResult, scene: str, provenance: str) -> dict[str, str]:
    """The episodes.csv row of a result, as the strings the file holds (so fresh and resumed rows agree)."""
    line = _csv_line({"scene": scene, "provenance": provenance, **result.row()})
    return dict(zip(COLUMNS, next(csv.reader([line]))))


class EpisodeStore:
    """episodes.csv of a report directory: the finished episodes, keyed by spec key."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.dropped_torn = False

    def load(self) -> dict[str, dict[str, str]]:
        """Finished rows by key; a torn last line (a kill mid-write) is cut off the file and dropped."""
        if not self.path.is_file():
            return {}
        raw = self.path.read_bytes()
        good = raw if raw.endswith(b"\n") or not raw else raw[: raw.rfind(b"\n") + 1]
        if len(good) != len(raw):
            self.dropped_torn = True
            with open(self.path, "r+b") as fh:
                fh.truncate(len(good))
                fh.flush()
                os.fsync(fh.fileno())
        text = good.decode("utf-8", errors="replace")
        if not text.strip():
            return {}
        reader = csv.reader(io.StringIO(text))
        header = next(reader)
        if header != COLUMNS:
            raise DataError(f"{self.path}: written by another version of pomp-eval (other columns); pass --restart to discard it, or use a new report directory")
        rows: dict[str, dict[str, str]] = {}
        for values in reader:
            if len(values) != len(COLUMNS):
                self.dropped_torn = True
                continue
            row = dict(zip(COLUMNS, values))
            rows[row["key"]] = row
        return rows

    def append(self, row: dict[str, str]) -> None:
        new = not self.path.is_file() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="") as fh:
            if new:
                fh.write(",".join(COLUMNS) + "\n")
            fh.write(_csv_line(row))
            fh.flush()
            os.fsync(fh.fileno())

    def rewrite(self, rows: Sequence[dict[str, str]]) -> None:
        atomic_write_text(self.path, ",".join(COLUMNS) + "\n" + "".join(_csv_line(r) for r in rows))
