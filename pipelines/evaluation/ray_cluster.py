"""Reaching a Ray cluster and cleaning up after a local one (`pipelines.evaluation.executors.run_ray`
runs the episodes on it).

`check_ray_address` probes a cluster first (TCP, then a gRPC server's HTTP/2 greeting; 5 s each),
so an unreachable or silent cluster is a one-line `PompError`, not minutes of Ray's retries. A
local Ray started here is shut down on every exit path; after a SIGKILL of the driver, Ray's own
death signal takes gcs_server and raylet, and `_reap_ray_session` (run by a small reaper process,
`_start_reaper`) kills what outlives them (its dashboard and runtime-env agents linger a minute
otherwise).
"""

from __future__ import annotations

import contextlib
import inspect
import os
import select
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from common.errors import PompError

#: Seconds `check_ray_address` waits for the TCP connect, then again for the server's greeting.
PROBE_TIMEOUT_S = 5.0
#: The HTTP/2 client preface and an empty SETTINGS frame; a gRPC server answers with SETTINGS.
_H2_GREETING = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])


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
