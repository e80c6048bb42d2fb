"""Helpers of the hostile-input probes (readers, writes and locks, checked writes, resources):
one-line error checks, a deadline that turns a hang into a failure, the commands run in process
(click's runner) or as child processes (for kills and file-size limits)."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path
from typing import Iterator

from click.testing import CliRunner

ROOT = Path(__file__).resolve().parents[2]
#: Lines C libraries print on stderr on their own (Open3D's PLY writer and reader): not ours to shape.
FOREIGN_PREFIXES = ("RPly:", "[Open3D", "\x1b[1;33m[Open3D")


def one_line_error(output: str, exit_code: int, code: int = 1) -> str:
    """The one ``Error: ...`` line of a failed command (AssertionError otherwise)."""
    lines = [ln for ln in output.splitlines() if ln.strip() and not ln.startswith(FOREIGN_PREFIXES) and not ln.startswith("Warning:")]
    assert exit_code == code and len(lines) == 1 and lines[0].startswith("Error:") and "Traceback" not in output, output[-3000:]
    return lines[0]


def exact_one_line_error(res) -> str:
    """The one ``Error: ...`` line of a click result that failed with exit code 1, whose output is
    that line and nothing else (no warning, no foreign library's line)."""
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith("Error:") and "Traceback" not in res.output, res.output
    return lines[0]


def count_hashes(monkeypatch) -> list[str]:
    """The names of the files `mapping.bundle.sha256_file` hashes from now on, in call order."""
    from mapping import bundle as bundle_module

    calls: list[str] = []
    real = bundle_module.sha256_file

    def counting(path):
        calls.append(Path(path).name)
        return real(path)

    monkeypatch.setattr(bundle_module, "sha256_file", counting)
    return calls


def cli_error(command, args: list[str], code: int = 1) -> str:
    res = CliRunner().invoke(command, [str(a) for a in args])
    return one_line_error(res.output, res.exit_code, code)


def cli_ok(command, args: list[str]):
    res = CliRunner().invoke(command, [str(a) for a in args])
    assert res.exit_code == 0, (res.output, res.exception)
    return res


class Hung(Exception):
    """A probe did not finish within its deadline (the code under test hung)."""


@contextlib.contextmanager
def deadline(seconds: float) -> Iterator[None]:
    """Raise `Hung` in the main thread if the block runs longer than `seconds` (SIGALRM: a blocking
    open() of a FIFO is interrupted too)."""

    def hung(signum, frame):
        raise Hung(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, hung)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


@contextlib.contextmanager
def memory_guard(extra_bytes: int = 1 << 30) -> Iterator[None]:
    """Cap this process's address space at its present size plus `extra_bytes` for the block, so
    a reader gone wrong on ``/dev/zero`` fails with a MemoryError instead of eating the machine."""
    import resource

    try:
        size = next(int(ln.split()[1]) * 1024 for ln in Path("/proc/self/status").read_text().splitlines() if ln.startswith("VmSize:"))
    except (OSError, StopIteration, ValueError):
        yield
        return
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    resource.setrlimit(resource.RLIMIT_AS, (size + extra_bytes, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def leftovers(d: Path) -> list[str]:
    """Temporaries and partial folders under `d`."""
    return sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.name.startswith(".tmp-") or ".partial-" in p.name)


def command_line(script: str, *args: str | Path) -> list[str]:
    """argv of a console script (``pomp-run``, ...) run by this interpreter with this tree first on the path."""
    module = script.removeprefix("pomp-").replace("-", "_")
    code = f"import sys; sys.argv[0] = {script!r}; from pipelines.cli import {module}_command; {module}_command()"
    return [sys.executable, "-c", code, *(str(a) for a in args)]


def child_env(**extra: str) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}", **extra}
    return env


def run_limited(argv: list[str], file_size_kib: int, timeout: float, cwd: Path | None = None) -> tuple[int, str, str]:
    """(status, stdout, stderr) of `argv` under ``ulimit -f`` (KiB) with SIGXFSZ ignored, so a write
    past the limit fails with EFBIG as on a full disk; status 124 if it ran past `timeout`."""
    import shlex

    script = f"trap '' XFSZ; ulimit -f {int(file_size_kib)}; exec {' '.join(shlex.quote(a) for a in argv)}"
    p = subprocess.Popen(["bash", "-c", script], cwd=cwd or ROOT, env=child_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        return 124, out, err
    return p.returncode, out, err


@contextlib.contextmanager
def small_tmpfs(where: Path, size: str) -> Iterator[Path | None]:
    """A tmpfs of `size` mounted at `where` (a full disk on demand), or None where this machine
    will not mount one (not root, no mount)."""
    where.mkdir(parents=True, exist_ok=True)
    ok = (os.geteuid() == 0 and shutil.which("mount") is not None
          and subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True).returncode == 0)
    try:
        yield where if ok else None
    finally:
        if ok:
            subprocess.run(["umount", "-l", str(where)], capture_output=True)
