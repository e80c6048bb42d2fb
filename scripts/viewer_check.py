"""Open each recording in Rerun's web viewer, screenshot it with headless Chromium and check the
pictures: what a person sees when they open build.rrd, run.rrd and eval.rrd (`make viewer-check`).

For each recording it starts the Rerun binary shipped in the wheel (``rerun_cli/rerun``, not the
``rerun`` wrapper script, so the process can be ended by its id) serving the file and the web
viewer on 127.0.0.1 with a temporary HOME (the CLI writes analytics settings there), drives a
headless Chromium over the DevTools pipe (software WebGL: ``renderer=webgl``; WebGPU crashes
there), waits until the picture stops changing, writes ``<out>/<name>.png`` and checks it with
numpy (`viewer_check_rules.py`: no view of the default layout is blank, and per recording what that
layout promises). Exit status 0 when every check passes, 1 otherwise; one line per check.

    .venv/bin/python scripts/viewer_check.py [RRD ...] [--out out/viewer_check] [--size 1600x1000]
"""

from __future__ import annotations

import argparse
import base64
import fcntl
import json
import os
import select
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from viewer_check_rules import check_screenshot  # scripts/ is on sys.path when this file runs

ROOT = Path(__file__).resolve().parents[1]

DEFAULT_RECORDINGS = ("out/demo/Home_901_1_bundle/build.rrd", "out/demo/run/run.rrd", "out/demo/eval/eval.rrd", "out/demo/sweep/eval.rrd")
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-gpu-sandbox",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
    "--hide-scrollbars", "--mute-audio",
)


def rerun_binary() -> Path:
    """The Rerun executable inside the installed wheel (rerun_cli/rerun)."""
    import rerun_cli

    path = Path(rerun_cli.__file__).parent / "rerun"
    if not path.is_file():
        raise SystemExit(f"viewer-check: no Rerun binary at {path} (is rerun-sdk installed in this Python?)")
    return path


def chromium_binary() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if (found := shutil.which(name)) is not None:
            return found
    raise SystemExit("viewer-check: chromium not found (Debian: apt-get install chromium; `make viewer-check` does it)")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_for_http(url: str, timeout_s: float, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the Rerun server exited with status {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=2):
                return
        except OSError:
            time.sleep(0.3)
    raise RuntimeError(f"{url} did not answer within {timeout_s:.0f} s")


@contextmanager
def serve(rrd: Path, home: Path, log: Path) -> Iterator[str]:
    """Serve `rrd` with Rerun's web viewer on 127.0.0.1; yields the viewer URL; ends the server by its id."""
    grpc, web = free_port(), free_port()
    env = dict(os.environ, HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"), XDG_DATA_HOME=str(home / ".local/share"))
    cmd = [str(rerun_binary()), str(rrd), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc), "--web-viewer-port", str(web)]
    with open(log, "wb") as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env)
    try:
        wait_for_http(f"http://127.0.0.1:{web}/", 30, proc)
        source = urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
        yield f"http://127.0.0.1:{web}/?url={source}&renderer=webgl"
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Browser:
    """Headless Chromium driven over ``--remote-debugging-pipe`` (fd 3: commands, fd 4: replies)."""

    def __init__(self, profile: Path, log: Path) -> None:
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()

        def fds() -> None:  # runs in the child before exec: the pipe ends on fds 3 and 4, inheritable
            high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_chrome_r, from_chrome_w)]
            for target, fd in zip((3, 4), high):
                os.dup2(fd, target, inheritable=True)

        cmd = [chromium_binary(), *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"]
        with open(log, "wb") as out:
            # its own process group, so its helpers can be ended with it by its id
            self.proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                         preexec_fn=fds, close_fds=False, start_new_session=True)
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._next, self._buf, self.session = 0, b"", None

    def call(self, method: str, timeout_s: float = 60.0, **params) -> dict:
        self._next += 1
        msg = {"id": self._next, "method": method, "params": params}
        if self.session is not None and not method.startswith("Target."):
            msg["sessionId"] = self.session
        os.write(self._to_chrome, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._next:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
            readable, _, _ = select.select([self._from_chrome], [], [], max(0.0, deadline - time.monotonic()))
            if not readable:
                break
            chunk = os.read(self._from_chrome, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self._buf += chunk
        raise RuntimeError(f"{method}: no reply within {timeout_s:.0f} s")

    def open(self, url: str, width: int, height: int) -> None:
        page = next(t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        self.session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)
        self.call("Page.navigate", url=url)

    def screenshot(self) -> np.ndarray:
        import cv2

        data = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1].copy()

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=10)
        except (RuntimeError, OSError):
            pass
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        os.close(self._to_chrome)
        os.close(self._from_chrome)


def settled_screenshot(browser: Browser, min_wait_s: float, max_wait_s: float, ready: Callable[[np.ndarray], bool]) -> tuple[np.ndarray, bool]:
    """(screenshot, settled): settled once the page is `ready` and two shots 2 s apart (nearly)
    agree; else the last shot after `max_wait_s`."""
    time.sleep(min_wait_s)
    t_end = time.monotonic() + max_wait_s
    last = browser.screenshot()
    while time.monotonic() < t_end:
        time.sleep(2.0)
        shot = browser.screenshot()
        changed = float(np.mean(np.any(shot != last, axis=-1))) if shot.shape == last.shape else 1.0
        if changed < 0.002 and ready(shot):
            return shot, True
        last = shot
    return last, False


def save_png(path: Path, rgb: np.ndarray) -> None:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), rgb[:, :, ::-1])


def shoot(rrd: Path, png: Path, size: tuple[int, int], max_wait_s: float) -> np.ndarray:
    """Serve `rrd`, open it in headless Chromium, write the settled screenshot to `png`."""
    with tempfile.TemporaryDirectory(prefix="viewer-check-") as tmp:
        tmp = Path(tmp)
        (tmp / "home").mkdir()
        with serve(rrd, tmp / "home", png.with_suffix(".rerun.log")) as url:
            browser = Browser(tmp / "chromium-profile", png.with_suffix(".chromium.log"))
            try:
                browser.open(url, *size)
                t0 = time.monotonic()
                shot, settled = settled_screenshot(browser, 8.0, max_wait_s, lambda im: not loading_screen(im))
                print(f"{rrd}: screenshot after {time.monotonic() - t0:.0f} s{'' if settled else ' (still changing)'}")
            finally:
                browser.close()
    save_png(png, shot)
    return shot


def loading_screen(rgb: np.ndarray) -> bool:
    """Rerun's loading page: nearly one colour everywhere."""
    return float(np.mean(np.abs(rgb.astype(np.int16) - np.median(rgb.reshape(-1, 3), axis=0)).max(axis=-1) > 12)) < 0.02


def name_of(rrd: Path) -> str:
    """out/demo/eval/eval.rrd → eval; out/demo/sweep/eval.rrd → sweep_eval (unique PNG names)."""
    stem = rrd.stem
    return stem if rrd.parent.name in ("run", "eval") or stem == "build" else f"{rrd.parent.name}_{stem}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recordings", nargs="*", type=Path, help="build.rrd, run.rrd, eval.rrd files (default: the demo's)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "viewer_check", help="where the PNGs go")
    ap.add_argument("--size", default="1600x1000", help="browser window, WIDTHxHEIGHT pixels")
    ap.add_argument("--max-wait", type=float, default=90.0, help="seconds to wait for the viewer to settle")
    args = ap.parse_args(argv)
    size = tuple(int(v) for v in args.size.lower().split("x"))
    recordings = args.recordings or [ROOT / p for p in DEFAULT_RECORDINGS if (ROOT / p).is_file() or "sweep" not in p]
    args.out.mkdir(parents=True, exist_ok=True)
    failures = 0
    for rrd in recordings:
        if not rrd.is_file():
            print(f"FAIL {rrd}: no such file (run `make demo` first)")
            failures += 1
            continue
        png = args.out / f"{name_of(rrd)}.png"
        try:
            shot = shoot(rrd, png, size, args.max_wait)
        except (RuntimeError, OSError, StopIteration) as exc:
            print(f"FAIL {rrd}: no screenshot ({exc})")
            failures += 1
            continue
        for ok, line in check_screenshot(rrd, shot):
            print(f"{'ok  ' if ok else 'FAIL'} {png.name}: {line}")
            failures += not ok
    print(f"viewer-check: screenshots in {args.out}; {'all checks passed' if not failures else f'{failures} check(s) failed'}")
    return 1 if failures else 0


if __name__ == "__main__":
    raise SystemExit(main())

