"""Where episodes run: in this process, in a pool of local processes, or on a Ray cluster.

Each executor takes a runner (a picklable top-level function ``EpisodeSpec -> EpisodeResult``) and
a list of specs, and yields results as they finish, in whatever order they finish; the caller owns
ordering, persistence and progress. Episodes are pure functions of their specs, so which executor
ran them changes nothing but the wall-clock columns.

- ``local``: `concurrent.futures.ProcessPoolExecutor` with the ``spawn`` start method (a clean
  interpreter per worker: no inherited numba/threads state; works the same on every OS), specs sent
  in small chunks so that per-task overhead stays negligible while progress and resume stay fine
  grained. With one worker the episodes run in this process.
- ``ray``: `ray.init(address=...)` (a local Ray with ``num_cpus=workers`` when no address is given),
  one remote task per chunk, results gathered with `ray.wait` as they finish. Ray is an optional
  extra (``pip install pomp-avs[ray]``) and is imported only here.

No orphans, clean failures:

- A local worker dies with its parent: Linux SIGKILLs it (``prctl(PR_SET_PDEATHSIG)``, armed only
  if the main thread spawns the pool, as the signal fires when the *spawning thread* exits and
  Python 3.11's pool spawns in `submit`, on the caller's thread), and a watchdog thread blocked on
  the parent's sentinel calls `os._exit` at its EOF. Workers ignore SIGINT (Ctrl-C reaches the
  whole group; the parent handles it). SIGTERM/SIGINT during a run kill the workers and raise
  `Interrupted`, so ``finally`` blocks run; the previous handlers come back after the run.
- A local Ray started here is shut down on every exit path; after a SIGKILL of this process, Ray's
  own death signal takes gcs_server and raylet, and `_reap_ray_session` kills what outlives them
  (its dashboard and runtime-env agents linger a minute otherwise). `check_ray_address` probes a
  cluster first (TCP, then a gRPC server's HTTP/2 greeting; 5 s each), so an unreachable or silent
  cluster is a one-line `PompError`, not minutes of Ray's retries.
"""

from __future__ import annotations

import contextlib
import ctypes
import inspect
import multiprocessing
import multiprocessing.connection
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from common.errors import PompError
from pipelines.episode.spec import EpisodeResult, EpisodeSpec

Runner = Callable[[EpisodeSpec], EpisodeResult]
EXECUTORS = ("local", "ray")
#: Seconds `check_ray_address` waits for the TCP connect, then again for the server's greeting.
PROBE_TIMEOUT_S = 5.0
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
#: The HTTP/2 client preface and an empty SETTINGS frame; a gRPC server answers with SETTINGS.
_H2_GREETING = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


class EpisodeFailed(PompError):
    """An episode raised; the message names it (finished episodes are kept for resume)."""


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGINT stopped a run (finished episodes are kept). A `KeyboardInterrupt`, so no ``except
    Exception`` in episode code swallows it; click ends the command with "Aborted!" and exit code 1."""


def default_workers() -> int:
    """All cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def chunked(specs: Sequence[EpisodeSpec], workers: int, chunk_size: int = 0) -> list[list[EpisodeSpec]]:
    """Split `specs` into chunks: `chunk_size` each, or (0) about four chunks per worker, at most 8 specs."""
    if chunk_size <= 0:
        chunk_size = max(1, min(8, len(specs) // max(1, 4 * workers)))
    return [list(specs[i : i + chunk_size]) for i in range(0, len(specs), chunk_size)]


def run_chunk(runner: Runner, specs: list[EpisodeSpec]) -> list[EpisodeResult]:
    """Run a chunk of episodes in order (the unit of work of both executors)."""
    out = []
    for spec in specs:
        try:
            out.append(runner(spec))
        except PompError:
            raise
        except Exception as exc:  # noqa: BLE001 - re-raised with the episode named
            raise EpisodeFailed(f"episode {spec.key()} ({spec.target} from {spec.start_image}, {spec.method}) failed: {type(exc).__name__}: {exc}") from exc
    return out


class _StopOnSignals:
    """While active: SIGTERM and SIGINT call `on_signal` (e.g. kill the workers), then raise `Interrupted`.
    Main thread only (where Python runs handlers); ignored signals stay ignored; old handlers come back."""

    def __init__(self, on_signal: Callable[[], None] | None = None) -> None:
        self._on_signal, self._previous = on_signal, {}
        self.received: Interrupted | None = None  # what the last signal raised

    def __enter__(self) -> _StopOnSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
        self.install()
        return self

    def install(self) -> None:
        """(Re)install the handlers: `ray.init` replaces the SIGTERM handler with its own."""
        if threading.current_thread() is threading.main_thread():
            for s, previous in self._previous.items():
                if previous not in (signal.SIG_IGN, None):  # None: set from C, cannot be restored
                    signal.signal(s, self._handle)

    def _handle(self, signum: int, frame: object) -> None:
        if self._on_signal is not None:
            self._on_signal()
        self.received = Interrupted(f"interrupted by {signal.Signals(signum).name}")
        raise self.received

    def __exit__(self, *exc: object) -> None:
        if threading.current_thread() is threading.main_thread():
            for s, previous in self._previous.items():
                if previous is not None:
                    signal.signal(s, previous)


def _worker_init(paths: list[str], parent_pid: int, death_signal: bool) -> None:
    # Spawned workers import the runner by module name; give them the parent's import path.
    for p in reversed(paths):
        if p not in sys.path:
            sys.path.insert(0, p)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group; the parent stops us
    if death_signal and sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass  # the watchdog below still covers it
    if os.getppid() != parent_pid:  # the parent died before the death signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="pomp-parent-watchdog", daemon=True).start()


def _watch_parent(parent_pid: int) -> None:
    """Exit this worker once its parent is gone: blocks on the parent's sentinel, else polls the ppid."""
    sentinel = getattr(multiprocessing.parent_process(), "sentinel", None)
    if sentinel is not None:
        multiprocessing.connection.wait([sentinel])  # ready at EOF: the parent's end closed, it exited
    while sentinel is None and os.getppid() == parent_pid:
        time.sleep(1.0)
    os._exit(1)


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """SIGKILL the pool's workers (Python 3.14 has ``pool.kill_workers()``; 3.11 keeps them in ``_processes``)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        with contextlib.suppress(OSError, ValueError):  # gone, or closed
            proc.kill()


def run_local(runner: Runner, specs: Sequence[EpisodeSpec], workers: int, chunk_size: int = 0) -> Iterator[EpisodeResult]:
    """Run `specs` in `workers` spawned processes (in this process if `workers` is 1)."""
    if not specs:
        return
    if workers <= 1:
        with _StopOnSignals():
            for spec in specs:
                yield from run_chunk(runner, [spec])
        return
    ctx = multiprocessing.get_context("spawn")
    chunks = chunked(specs, workers, chunk_size)
    # This thread spawns the workers (in submit, below); a death signal tied to another thread than
    # the main one could fire while the pool is still in use, so there the watchdog works alone.
    initargs = ([p for p in sys.path if p], os.getpid(), threading.current_thread() is threading.main_thread())
    pool = ProcessPoolExecutor(max_workers=min(workers, len(chunks)), mp_context=ctx, initializer=_worker_init, initargs=initargs)
    try:
        with _StopOnSignals(on_signal=lambda: _kill_workers(pool)):
            pending = {pool.submit(run_chunk, runner, c) for c in chunks}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield from fut.result()
    except BaseException:  # a failed episode, a signal, a caller that stopped: nobody takes the running chunks' results
        _kill_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _split_address(address: str) -> tuple[str, int]:
    """Host and port of ``host[:port]`` (a GCS, port 6379 by default) or ``ray://host[:port]`` (Ray Client, 10001)."""
    rest, default = (address[len("ray://") :], 10001) if address.startswith("ray://") else (address, 6379)
    host, sep, port = rest.split("/", 1)[0].rpartition(":")
    host, port = (host, port) if sep else (port, "")
    try:
        return host.strip("[]"), int(port) if port else default  # [IPv6]:port
    except ValueError:
        raise PompError(f"--ray-address {address!r}: port {port!r} is not a number") from None


def _probe(host: str, port: int, timeout_s: float) -> str | None:
    """Why nothing usable answers at host:port (None: a gRPC server greeted us, or TLS, where only TCP is tried)."""
    try:
        with socket.create_connection((host, port), timeout=timeout_s) as sock:
            if os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true"):
                return None
            sock.sendall(_H2_GREETING)
            head = b""
            while len(head) < 9 and (part := sock.recv(9 - len(head))):
                head += part
    except socket.timeout:
        return f"no answer within {timeout_s:g} s"
    except socket.gaierror as exc:
        return f"unknown host ({exc.strerror})"
    except OSError as exc:  # ConnectionRefusedError: "Connection refused"
        return (exc.strerror or type(exc).__name__).lower()
    if len(head) < 9 or head[3] != 0x04:  # the first frame of a gRPC server is SETTINGS (type 4)
        return "the server there does not speak gRPC (not a Ray GCS or Ray Client port?)"
    return None


def check_ray_address(address: str, timeout_s: float = PROBE_TIMEOUT_S) -> None:
    """Raise a one-line `PompError` unless a Ray cluster may answer at `address` (``host:port``,
    ``ray://host:port`` or ``auto``), within about 2 × `timeout_s` seconds."""
    target = address
    if address == "auto":
        try:
            from ray._private.services import canonicalize_bootstrap_address

            target = canonicalize_bootstrap_address("auto") or ""
        except ImportError:  # Ray moved it: ray.init looks for the cluster itself
            return
        except (ConnectionError, ValueError) as exc:
            raise PompError(f"cannot reach the Ray cluster at auto: {str(exc).strip()}") from None
        if not target:
            return
    reason = _probe(*_split_address(target), timeout_s)
    if reason:
        shown = address if target == address else f"{address} ({target})"
        raise PompError(f"cannot reach the Ray cluster at {shown}: {reason}")


def _proc_table() -> dict[int, tuple[int, bytes, bytes]]:
    """pid → (parent pid, start time in clock ticks since boot, state) of every process (Linux /proc)."""
    table = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat", "rb") as fh:
                    fields = fh.read().rsplit(b")", 1)[1].split()
                table[int(name)] = (int(fields[1]), fields[19], fields[0])
            except (OSError, IndexError, ValueError):  # gone meanwhile
                continue
    return table


def _reap_ray_session(driver: int, skip: list[int]) -> None:
    """The reaper (``python -I -c``, stdlib only): kill the Ray processes `driver` starts once it is gone.

    Until a line ``started`` comes on stdin, each new child of `driver` (not in `skip`) is a root;
    every second each descendant of a root is recorded by pid and start time (a reused pid is never
    hit). EOF on stdin (the driver closed the pipe or died) SIGKILLs the recorded ones still alive."""
    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(s, signal.SIG_IGN)  # only the end of the driver's pipe counts
    skip = set(skip) | {os.getpid()}
    tracked: dict[int, bytes] = {}
    adopting = True

    def refresh() -> dict[int, tuple[int, bytes, bytes]]:
        procs = _proc_table()
        children: dict[int, list[int]] = {}
        for pid, (ppid, _, _) in procs.items():
            children.setdefault(ppid, []).append(pid)
        stack = [p for p, start in tracked.items() if p in procs and procs[p][1] == start]
        if adopting:
            stack += [p for p in children.get(driver, ()) if p not in skip]
        seen = set()
        while stack:
            pid = stack.pop()
            if pid not in seen and tracked.setdefault(pid, procs[pid][1]) == procs[pid][1]:
                seen.add(pid)
                stack.extend(children.get(pid, ()))
        return procs

    while True:
        refresh()
        if select.select([0], [], [], 1.0)[0]:
            data = os.read(0, 4096)
            if not data:
                break
            if b"started" in data:
                refresh()
                adopting = False
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        procs = refresh()
        alive = [p for p, start in tracked.items() if p in procs and procs[p][1] == start and procs[p][2] not in (b"Z", b"X")]
        if not alive:
            return
        for pid in alive:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.1)


def _start_reaper() -> subprocess.Popen | None:
    """Start the reaper of the local Ray about to start (`_reap_ray_session`)."""
    me = os.getpid()
    try:  # no /proc (not Linux: there Ray's own reaper kills its process group) or no source: no reaper
        skip = sorted(pid for pid, (ppid, _, _) in _proc_table().items() if ppid == me)
        code = f"import contextlib, os, select, signal, time\n{inspect.getsource(_proc_table)}\n{inspect.getsource(_reap_ray_session)}\n_reap_ray_session({me}, {skip!r})\n"
    except OSError:
        return None
    return subprocess.Popen([sys.executable, "-I", "-c", code], stdin=subprocess.PIPE, bufsize=0, stdout=subprocess.DEVNULL, start_new_session=True)


def _stop_reaper(reaper: subprocess.Popen | None) -> None:
    """Close the reaper's pipe: it kills what is left of the local Ray, then exits."""
    if reaper is not None:
        with contextlib.suppress(OSError, subprocess.TimeoutExpired):
            reaper.stdin.close()
            reaper.wait(timeout=10)


def _connect_ray(ray: Any, address: str | None, workers: int) -> None:
    """`ray.init` the cluster at `address`, or a new local Ray of `workers` CPUs if None."""
    repo = str(Path(__file__).resolve().parents[2])  # the checkout: pipelines/evaluation/ is two below it
    env = {"env_vars": {"PYTHONPATH": os.pathsep.join([repo, *[p for p in sys.path if p and Path(p).is_dir()]])}}
    if not address:  # "local": a new Ray even where RAY_ADDRESS or a `ray start` cluster would be found
        ray.init(address="local", num_cpus=workers, include_dashboard=False, runtime_env=env, log_to_driver=False)
        return
    check_ray_address(address)
    try:
        ray.init(address=address, runtime_env=env, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise PompError(f"cannot connect to the Ray cluster at {address}: {str(exc).strip()}") from None


def run_ray(runner: Runner, specs: Sequence[EpisodeSpec], workers: int, address: str | None = None, chunk_size: int = 0) -> Iterator[EpisodeResult]:
    """Run `specs` as Ray tasks on the cluster at `address` (default ``RAY_ADDRESS``; ``local`` or
    neither: a local Ray of `workers` CPUs, shut down when the run ends however it ends)."""
    try:
        import ray
    except ImportError:
        raise PompError("--executor ray needs Ray: pip install 'pomp-avs[ray]' (or pip install ray)") from None
    if not specs:
        return
    address = address or os.environ.get("RAY_ADDRESS") or None
    address = None if address == "local" else address
    started, reaper = False, None
    with _StopOnSignals() as guard:
        try:
            if not ray.is_initialized():
                started = True
                reaper = None if address else _start_reaper()
                _connect_ray(ray, address, workers)
                with contextlib.suppress(OSError, AttributeError):  # None; or gone. Ray is up: adopt no more
                    reaper.stdin.write(b"started\n")
                guard.install()  # ray.init put its own SIGTERM handler in place of ours
            yield from _gather_ray(ray, runner, specs, workers, chunk_size)
        except KeyboardInterrupt as exc:  # Ray turns what a handler raises inside ray.wait into a bare one
            raise (guard.received or exc) from None
        finally:
            if started:
                ray.shutdown()
                _stop_reaper(reaper)


def _gather_ray(ray: Any, runner: Runner, specs: Sequence[EpisodeSpec], workers: int, chunk_size: int) -> Iterator[EpisodeResult]:
    remote_chunk = ray.remote(num_cpus=1)(run_chunk)
    runner_ref = ray.put(runner)
    cpus = int(ray.cluster_resources().get("CPU", workers)) or workers
    pending = [remote_chunk.remote(runner_ref, c) for c in chunked(specs, cpus, chunk_size)]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            try:
                results = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None)
                if isinstance(cause, PompError):
                    raise type(cause)(*cause.args) from None
                raise
            yield from results


def run_episodes(runner: Runner, specs: Sequence[EpisodeSpec], executor: str = "local", workers: int | None = None, ray_address: str | None = None, chunk_size: int = 0) -> Iterator[EpisodeResult]:
    """Dispatch to the named executor; results come back as they finish."""
    workers = workers or default_workers()
    if executor == "local":
        return run_local(runner, specs, workers, chunk_size)
    if executor == "ray":
        return run_ray(runner, specs, workers, ray_address, chunk_size)
    raise PompError(f"executor {executor!r} is not one of {EXECUTORS}")
