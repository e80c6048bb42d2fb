"""The README's "Quick tour on the tiny scene" and its "Python API" run as written.

The fenced ``bash`` block under that heading is parsed out of README.md, ``out/tour`` is replaced by
a temporary folder, and each line runs as a subprocess with the console scripts installed beside
this interpreter (``.venv/bin/pomp-*``). Every line must exit 0, and the files the README promises
must be there: the bundle's manifest.json, the run's episode.json, the evaluation's table.md. The
``python`` blocks under "Python API" run one after the other in one interpreter, in a temporary
folder, with the repository on ``PYTHONPATH`` (as a notebook opened at its root has it).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
HEADING = "## Quick tour on the tiny scene"
API_HEADING = "## Python API (from a notebook)"
TOUR_DIR = "out/tour"
#: The commands the tour must show a newcomer (a block emptied by an edit fails here, not silently).
EXPECTED_PROGRAMS = {"pomp-make-scene", "pomp-data", "pomp-build-map", "pomp-run", "pomp-eval"}
COMMAND_TIMEOUT_S = 600


def tour_lines(readme_text: str) -> list[str]:
    """The command lines of the first ``bash`` block after `HEADING` (blank lines and comments
    left out; a line ending in a backslash joined with the next)."""
    start = readme_text.index(HEADING)  # ValueError: the heading was renamed
    match = re.compile(r"^```bash\n(.*?)^```", re.S | re.M).search(readme_text, start)
    assert match, f"no ```bash block under {HEADING!r}"
    next_heading = readme_text.find("\n## ", start + len(HEADING))
    assert next_heading == -1 or match.start() < next_heading, f"the bash block is not in the section {HEADING!r}"
    lines, pending = [], ""
    for raw in match.group(1).splitlines():
        line = pending + raw.strip()
        if line.endswith("\\"):
            pending = line[:-1] + " "
            continue
        pending = ""
        if line and not line.startswith("#"):
            lines.append(line)
    return lines


def argv(line: str, tour: Path) -> list[str]:
    """One README line → the argv to run: ``out/tour`` → `tour`, ``.venv/bin/pomp-x`` (or a bare
    ``pomp-x``) → the console script beside `sys.executable`."""
    words = shlex.split(line.replace(TOUR_DIR, str(tour)))
    program = Path(words[0]).name
    assert program.startswith("pomp-"), f"the tour runs only the pomp-* commands, not {words[0]!r}"
    script = Path(sys.executable).parent / program
    assert script.exists(), f"{script} is not installed (pip install -e .)"
    return [str(script), *words[1:]]


def test_tour_block_is_parsed():
    lines = tour_lines(README.read_text())
    assert 4 <= len(lines) <= 8, lines
    assert {Path(shlex.split(line)[0]).name for line in lines} >= EXPECTED_PROGRAMS
    assert all(TOUR_DIR in line for line in lines), "every tour line works under out/tour"


@pytest.mark.slow
def test_readme_quick_tour_runs(tmp_path):
    tour = tmp_path / "tour"
    failures, outputs = [], {}
    for line in tour_lines(README.read_text()):  # every line runs, even after a failure
        proc = subprocess.run(argv(line, tour), cwd=tmp_path, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
        outputs[line] = proc.stdout
        if proc.returncode != 0:
            tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-8:])
            failures.append(f"{line}\n  exit {proc.returncode}:\n{tail}")
    assert not failures, "README quick-tour lines failed:\n\n" + "\n\n".join(failures)

    assert (tour / "bundle" / "manifest.json").is_file()
    assert (tour / "run" / "episode.json").is_file()
    assert (tour / "eval" / "table.md").is_file()
    # The documented target is one the tiny scene really has.
    present = (tour / "scene" / "present_instance_names.txt").read_text().split()
    targets = [m.group(1) for line in outputs for m in [re.search(r"--target\s+(\S+)", line)] if m]
    assert targets and set(targets) <= set(present), (targets, present)
    # --show-config lists the dotted keys the README documents.
    shown = "".join(out for line, out in outputs.items() if "--show-config" in line)
    if any("--show-config" in line for line in outputs):
        assert "planner.search.n_simulations" in shown


def api_blocks(readme_text: str) -> list[str]:
    """The ``python`` blocks of the section under `API_HEADING`."""
    start = readme_text.index(API_HEADING)  # ValueError: the heading was renamed
    end = readme_text.find("\n## ", start + len(API_HEADING))
    section = readme_text[start : end if end != -1 else None]
    return re.compile(r"^```python\n(.*?)^```", re.S | re.M).findall(section)


def test_api_blocks_are_parsed():
    blocks = api_blocks(README.read_text())
    assert len(blocks) >= 3 and all(len(b.strip().splitlines()) <= 8 for b in blocks), blocks  # about five lines each
    code = "\n".join(blocks)
    for step in ("build_map(", "run_episode(", "evaluate(", "gymnasium.make("):
        assert step in code


@pytest.mark.slow
def test_readme_python_api_runs(tmp_path):
    code = "\n".join(api_blocks(README.read_text()))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "out/nb/bundle/manifest.json").is_file() and (tmp_path / "out/nb/run/run.rrd").is_file()
    table = (tmp_path / "out/nb/eval/table.md").read_text()
    assert "| POMP |" in table and "| Greedy agent (Gymnasium) |" in table
