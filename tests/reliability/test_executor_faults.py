"""Faults injected into the executors (`pipelines.evaluation.executors`): the parent killed with
SIGKILL or stopped with SIGTERM while its local workers or its own local Ray run episodes, and
cluster addresses where nothing (or nothing Ray) answers. Whatever happens, no process of the
run may outlive it by more than a few seconds, and a failure is prompt and one line.

The evaluations run in a child Python (`_DRIVER`) with `sleepy_runner`, a stand-in for the episode
runner that records which process ran it and then sleeps, so that the kills land mid-episode;
no map bundle is needed. Linux only: the tests read /proc."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.errors import PompError
from pipelines.episode.spec import EpisodeSpec
from pipelines.evaluation import executors
from pipelines.evaluation.executors import check_ray_address, run_ray

ROOT = Path(__file__).resolve().parents[2]
DIR_ENV = "POMP_TEST_FAULT_DIR"
#: Seconds a process of a dead run may linger before the test fails.
GONE_WITHIN_S = 5.0

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux only)")

try:
    import ray  # noqa: F401

    HAVE_RAY = True
except ImportError:  # the Ray tests then fail, they do not skip: Ray is a test dependency (.[dev])
    HAVE_RAY = False


def sleepy_runner(spec: EpisodeSpec) -> tuple[str, int]:
    """Records ``<start image>.<pid>`` in $POMP_TEST_FAULT_DIR, then returns at once (start images
    ``quick*``), raises (``fail*``) or sleeps a minute. Executors do not look into results."""
    (Path(os.environ[DIR_ENV]) / f"{spec.start_image}.{os.getpid()}").touch()
    if spec.start_image.startswith("fail"):
        raise RuntimeError("boom")
    if not spec.start_image.startswith("quick"):
        time.sleep(60)
    return spec.start_image, os.getpid()


def specs(n_quick: int, n_slow: int, n_fail: int = 0) -> list[EpisodeSpec]:
    names = [f"quick_{i}" for i in range(n_quick)] + [f"fail_{i}" for i in range(n_fail)] + [f"slow_{i}" for i in range(n_slow)]
    return [EpisodeSpec(bundle_dir="/no/bundle", target="t", start_image=name) for name in names]


# The child: MODE N_QUICK N_SLOW [N_FAIL]. Prints "result <image>" per result as it comes (what the
# caller of an executor would append to episodes.csv) and, for the Ray modes, what it checked.
_DRIVER = r"""
import os, signal, sys, threading
from pipelines.evaluation.executors import check_ray_address, run_local, run_ray
from tests.reliability.test_executor_faults import sleepy_runner, specs
mode, *counts = sys.argv[1:]
jobs = specs(*map(int, counts))

def consume(results):
    for image, _ in results:
        print("result", image, flush=True)
        if mode == "ray-probe":
            import ray
            check_ray_address(ray.get_runtime_context().gcs_address)  # a real GCS passes the probe
            print("probe-ok", flush=True)

if mode == "local":
    consume(run_local(sleepy_runner, jobs, workers=2, chunk_size=1))
elif mode == "local-thread":  # the pool spawned by another thread than the main one: no death signal
    t = threading.Thread(target=consume, args=(run_local(sleepy_runner, jobs, workers=2, chunk_size=1),))
    t.start(); t.join()
elif mode in ("ray", "ray-probe"):
    try:
        consume(run_ray(sleepy_runner, jobs, workers=2, chunk_size=1))
    except Exception as exc:
        print("raised", type(exc).__name__, flush=True)
    import ray
    print("initialized-after", ray.is_initialized(), flush=True)
    print("sigterm-restored", signal.getsignal(signal.SIGTERM) is signal.SIG_DFL, flush=True)
print("end", flush=True)
"""


def _proc() -> dict[int, tuple[int, str]]:
    """pid → (parent pid, state) of every process."""
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                fields = Path(f"/proc/{name}/stat").read_bytes().rsplit(b")", 1)[1].split()
                out[int(name)] = (int(fields[1]), fields[0].decode())
            except (OSError, IndexError):
                continue
    return out


def _descendants(root: int) -> set[int]:
    procs = _proc()
    found, stack = set(), [root]
    while stack:
        parent = stack.pop()
        kids = [p for p, (ppid, _) in procs.items() if ppid == parent and p not in found]
        found.update(kids)
        stack.extend(kids)
    return found


def _alive(pids: set[int]) -> set[int]:
    procs = _proc()
    return {p for p in pids if p in procs and procs[p][1] not in ("Z", "X")}  # a zombie holds no memory


def _assert_gone(pids: set[int], within_s: float, what: str) -> None:
    """Fail unless none of `pids` lives `within_s` seconds from now (the survivors are killed then)."""
    t0 = time.monotonic()
    while (left := _alive(pids)) and time.monotonic() - t0 < within_s:
        time.sleep(0.05)
    for pid in left:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"still alive {within_s:g} s after {what}: {sorted(left)}"


class Driver:
    """The child Python running an evaluation; its stdout lines are collected by a thread."""

    def __init__(self, tmp_path: Path, *args: object) -> None:
        self.dir = tmp_path / "pids"
        self.dir.mkdir(parents=True)
        env = {**os.environ, DIR_ENV: str(self.dir), "PYTHONPATH": str(ROOT)}
        env.pop("RAY_ADDRESS", None)
        self.proc = subprocess.Popen([sys.executable, "-c", _DRIVER, *map(str, args)], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # Read by threads: a process that outlives the driver keeps its pipes open (no EOF).
        self.lines: list[str] = []
        self.err: list[str] = []
        self._readers = [threading.Thread(target=lambda out=out, into=into: into.extend(ln.rstrip("\n") for ln in out), daemon=True) for out, into in ((self.proc.stdout, self.lines), (self.proc.stderr, self.err))]
        for reader in self._readers:
            reader.start()

    def runner_pids(self) -> set[int]:
        return {int(p.suffix[1:]) for p in self.dir.iterdir()}

    def wait_for(self, n_slow_running: int, n_results: int = 0, timeout_s: float = 60.0) -> None:
        """Until `n_slow_running` slow episodes have started and `n_results` results came out."""
        t0 = time.monotonic()
        while len(list(self.dir.glob("slow_*"))) < n_slow_running or sum(ln.startswith("result") for ln in self.lines) < n_results:
            assert self.proc.poll() is None, f"the driver ended early: {self.err}"
            assert time.monotonic() - t0 < timeout_s, f"no runner started in {timeout_s} s: {self.lines}"
            time.sleep(0.05)

    def finish(self, timeout_s: float) -> tuple[int, str]:
        """Exit code and stderr (killed, and the test failed, if it takes longer than `timeout_s`)."""
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            pytest.fail(f"the driver did not exit within {timeout_s} s of the signal")
        for reader in self._readers:
            reader.join(2)
        return self.proc.returncode, "\n".join(self.err)


# --- local processes ---------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["local", "local-thread"])
def test_sigkill_of_the_parent_takes_its_local_workers_within_seconds(tmp_path, mode):
    """SIGKILL of the parent mid-episode: its workers (and the resource tracker) die with it, by the
    kernel's death signal (main thread) or by the watchdog alone (pool spawned by another thread)."""
    drv = Driver(tmp_path, mode, 0, 4)
    drv.wait_for(n_slow_running=2)
    workers = drv.runner_pids()
    everyone = _descendants(drv.proc.pid)
    assert workers <= everyone and len(workers) == 2
    drv.proc.send_signal(signal.SIGKILL)
    drv.finish(timeout_s=5)
    _assert_gone(everyone, GONE_WITHIN_S, "SIGKILL of their parent")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_sigterm_stops_the_run_promptly_keeping_the_finished_results(tmp_path, sig):
    """SIGTERM / SIGINT mid-episode: the parent exits non-zero within seconds (not after the minute
    its running episodes would take), its workers are gone, the finished results came out first."""
    drv = Driver(tmp_path, "local", 2, 4)
    drv.wait_for(n_slow_running=2, n_results=2)
    everyone = _descendants(drv.proc.pid)
    t0 = time.monotonic()
    drv.proc.send_signal(sig)
    code, err = drv.finish(timeout_s=GONE_WITHIN_S)
    assert time.monotonic() - t0 < GONE_WITHIN_S and code != 0, (code, err)
    assert "Interrupted: interrupted by " + sig.name in err and "end" not in drv.lines
    assert sorted(ln for ln in drv.lines if ln.startswith("result")) == ["result quick_0", "result quick_1"]
    _assert_gone(everyone, 1.0, "their parent exited")


@pytest.mark.parametrize("workers", [1, 2])
def test_signal_handlers_are_the_callers_again_after_a_run(workers):
    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    results = list(executors.run_local(_quick, specs(3, 0), workers=workers, chunk_size=1))
    assert sorted(image for image, _ in results) == ["quick_0", "quick_1", "quick_2"]
    assert {s: signal.getsignal(s) for s in before} == before


def _quick(spec: EpisodeSpec) -> tuple[str, int]:
    return spec.start_image, os.getpid()


# --- Ray ---------------------------------------------------------------------------------------


def _needs_ray() -> None:
    assert HAVE_RAY, "ray is not importable: install the test extras (pip install -e '.[dev]')"


def test_sigkill_of_a_driver_that_started_ray_leaves_no_ray_process(tmp_path):
    """SIGKILL of a driver whose run started a local Ray: gcs_server, raylet, the agents, the workers
    and the reaper are all gone within seconds (Ray alone leaves its agents for about a minute)."""
    _needs_ray()
    drv = Driver(tmp_path, "ray", 0, 4)
    drv.wait_for(n_slow_running=2)
    session = _descendants(drv.proc.pid)
    assert drv.runner_pids() <= session and len(session) >= 6  # gcs, raylet, agents, 2 workers, reaper...
    drv.proc.send_signal(signal.SIGKILL)
    drv.finish(timeout_s=5)
    _assert_gone(session, GONE_WITHIN_S, "SIGKILL of the driver")


def test_sigterm_of_a_driver_that_started_ray_shuts_it_down(tmp_path):
    _needs_ray()
    drv = Driver(tmp_path, "ray", 0, 4)
    drv.wait_for(n_slow_running=2)
    session = _descendants(drv.proc.pid)
    drv.proc.send_signal(signal.SIGTERM)
    code, err = drv.finish(timeout_s=15)
    assert code != 0 and "Interrupted: interrupted by SIGTERM" in err, (code, err[-2000:])
    _assert_gone(session, GONE_WITHIN_S, "the driver exited")


@pytest.mark.slow  # two Ray starts: about 10-20 s
def test_a_started_ray_is_shut_down_when_the_run_ends_or_fails(tmp_path):
    """Normal end, then a failed episode: each time Ray is down and its processes gone before the
    driver goes on, and the SIGTERM handler is the default again. A real GCS passes the probe."""
    _needs_ray()
    for args, raised in (((2, 0), None), ((0, 0, 1), "EpisodeFailed")):
        drv = Driver(tmp_path / str(len(args)), "ray-probe", *args)
        code, err = drv.finish(timeout_s=120)
        assert code == 0, err[-3000:]
        assert ("probe-ok" in drv.lines) == (raised is None), drv.lines
        assert (f"raised {raised}" in drv.lines) == (raised is not None), drv.lines
        assert "initialized-after False" in drv.lines and "sigterm-restored True" in drv.lines, drv.lines


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("scheme", ["", "ray://"])
def test_an_unreachable_ray_address_fails_at_once_in_one_line(scheme):
    _needs_ray()
    address = f"{scheme}127.0.0.1:{_free_port()}"
    t0 = time.monotonic()
    with pytest.raises(PompError, match=f"cannot reach the Ray cluster at {address}: connection refused") as err:
        next(run_ray(_quick, specs(1, 0), workers=1, address=address))
    assert time.monotonic() - t0 < 30 and "\n" not in str(err.value)


@pytest.mark.parametrize(("reply", "reason"), [(None, "no answer within 0.5 s"), (b"HTTP/1.1 400 Bad Request\r\n\r\n", "does not speak gRPC")])
def test_a_ray_address_where_nothing_ray_answers_fails_in_one_line(reply, reason):
    """A port that accepts and stays silent (a black hole), or answers something else than gRPC:
    Ray itself would retry for minutes; the probe says why in one line."""
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    held = []

    def serve() -> None:
        conn, _ = server.accept()
        held.append(conn)
        if reply:
            conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    try:
        t0 = time.monotonic()
        with pytest.raises(PompError, match=reason):
            check_ray_address(f"127.0.0.1:{port}", timeout_s=0.5)
        assert time.monotonic() - t0 < 5
    finally:
        server.close()
        for conn in held:
            conn.close()


def test_ray_addresses_are_split_into_host_and_port():
    split = executors._split_address
    assert split("10.0.0.5:6380") == ("10.0.0.5", 6380)
    assert split("head") == ("head", 6379)
    assert split("ray://head") == ("head", 10001)
    assert split("ray://head:10002") == ("head", 10002)
    assert split("[::1]:6379") == ("::1", 6379)
    with pytest.raises(PompError, match="port 'x' is not a number"):
        split("head:x")
