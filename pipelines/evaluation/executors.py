"""Where episodes run: in this process, in a pool of local processes, or on a Ray cluster.

Each executor takes a runner (a picklable top-level function ``EpisodeSpec -> EpisodeResult``) and
a list of specs, and yields results as they finish, in whatever order they finish; the caller owns
ordering, persistence and progress. Episodes are pure functions of their specs, so which executor
ran them changes nothing but the wall-clock columns.

- ``local``: `concurrent.futures.ProcessPoolExecutor`, specs sent in small chunks so that per-task
  overhead stays negligible while progress and resume stay fine grained. With one worker the
  episodes run in this process. With more, workers *start warm* (`warm_start_method`): where the
  runner has a ``warm_up(spec)`` (`pipelines.evaluation.evaluate.default_runner`: a two-move
  episode of the spec, its result dropped), this process first warms up on one spec of each method,
  which imports the episode code, loads numba's compiled kernels and reads the bundles and scenes;
  on Linux the workers are then forked from it and begin where it stands, so a worker's first
  episode costs what its tenth does, and the start-up is paid once, not once per worker. Where forking is
  unsafe (not Linux, or this process has imported torch or open3d, whose OpenMP / TBB thread pools
  do not survive a fork) the workers are spawned as clean interpreters instead, each paying its
  own imports and kernel loads.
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
import multiprocessing
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from common.errors import PompError
from pipelines.episode.spec import EpisodeResult, EpisodeSpec
from pipelines.evaluation.ray_cluster import _connect_ray, _split_address, _start_reaper, _stop_reaper, check_ray_address  # noqa: F401

Runner = Callable[[EpisodeSpec], EpisodeResult]
EXECUTORS = ("local", "ray")
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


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
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a forked worker would keep the parent's handler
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


#: Modules whose thread pools (OpenMP, TBB) do not survive a fork: with one imported, workers are spawned.
FORK_UNSAFE_MODULES = ("torch", "open3d")


def warm_start_method() -> str:
    """``fork`` where the workers can start from this (warm) process, else ``spawn`` (see the module)."""
    if not sys.platform.startswith("linux") or any(m in sys.modules for m in FORK_UNSAFE_MODULES):
        return "spawn"
    return "fork"


def warm_up(runner: Runner, specs: Sequence[EpisodeSpec]) -> None:
    """The runner's ``warm_up`` on the first spec of each method, in this process, when it has one
    and the workers will be forked from here (best effort: a failing warm-up only costs the
    workers their warm start; the episode itself reports the error)."""
    warm = getattr(runner, "warm_up", None)
    if warm is None or warm_start_method() != "fork":
        return
    for spec in {s.method: s for s in reversed(specs)}.values():
        with contextlib.suppress(Exception):
            warm(spec)


def run_local(runner: Runner, specs: Sequence[EpisodeSpec], workers: int, chunk_size: int = 0) -> Iterator[EpisodeResult]:
    """Run `specs` in `workers` processes that start warm (in this process if `workers` is 1)."""
    if not specs:
        return
    if workers <= 1:
        with _StopOnSignals():
            for spec in specs:
                yield from run_chunk(runner, [spec])
        return
    with _StopOnSignals():
        warm_up(runner, specs)
    ctx = multiprocessing.get_context(warm_start_method())
    for stream in (sys.stdout, sys.stderr):  # a forked worker must not write this process's pending output again
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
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
