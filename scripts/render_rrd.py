"""Render a Rerun recording (.rrd) to a PNG without a display.

The recording is served by rerun's own web viewer (``rerun --serve-web FILE.rrd``) and
opened in headless Chromium with software WebGL (SwiftShader); the page is captured over
the DevTools protocol, spoken through a pipe (``--remote-debugging-pipe``), so nothing
beyond the standard library, the ``rerun`` command and Chromium is needed (Debian:
``apt-get install chromium``). Chromium's one-shot ``--screenshot`` would capture the
loading page: the viewer needs tens of seconds to start with software rendering, so this
script waits until two screenshots a few seconds apart are identical. The viewer's welcome
page is still too, while the recording is being streamed in: on a busy machine, where that
takes minutes, pass a longer --min-wait (the docs/ screenshot needed 240 s). The web viewer
draws tens of thousands of time-series *points* very slowly in software; lines are fast
(esekf's recordings use lines only).

The screenshot in docs/ was made with

    PYTHONPATH=. python -m esekf.cli replay                      # ./broad_01_...rrd
    python scripts/render_rrd.py broad_01_undisturbed_slow_rotation_A.rrd docs/replay.png --colors 128 \
        --min-wait 240 --max-wait 600
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def find_rerun() -> str:
    here = Path(sys.executable).with_name("rerun")
    exe = str(here) if here.exists() else shutil.which("rerun")
    if not exe:
        sys.exit("render_rrd: the `rerun` command (rerun-sdk) is not on PATH")
    return exe


def find_chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome", "chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    sys.exit("render_rrd: Chromium not found (Debian: apt-get install -y chromium)")


def stop_group(proc: subprocess.Popen) -> None:
    """Stop a process started with start_new_session=True, and its children."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=5)
            return
        except subprocess.TimeoutExpired:
            continue


class DevTools:
    """The DevTools protocol over Chromium's pipe: NUL-terminated JSON, fd 3 in, fd 4 out."""

    def __init__(self, chromium: str, flags: list[str], log) -> None:
        to_child_r, self._w = os.pipe()
        self._r, from_child_w = os.pipe()

        # The child reads commands on fd 3 and writes replies on fd 4.
        def setup() -> None:
            os.dup2(to_child_r, 3)
            os.dup2(from_child_w, 4)

        self.proc = subprocess.Popen(
            [chromium, "--remote-debugging-pipe", *flags],
            # 3 and 4 too: the descriptors not passed are closed after preexec_fn has run.
            pass_fds=tuple(sorted({3, 4, to_child_r, from_child_w})),
            preexec_fn=setup,
            stdout=subprocess.DEVNULL,
            stderr=log,
            start_new_session=True,
        )
        os.close(to_child_r)
        os.close(from_child_w)
        self._buf = b""
        self._id = 0
        self.events: list[dict] = []

    def call(
        self, method: str, params: dict | None = None, session: str | None = None, timeout_s: float = 60.0
    ) -> dict:
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._w, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            while b"\0" in self._buf:
                raw, self._buf = self._buf.split(b"\0", 1)
                reply = json.loads(raw)
                if reply.get("id") == self._id:
                    if "error" in reply:
                        raise RuntimeError(f"{method}: {reply['error']}")
                    return reply.get("result", {})
                if "method" in reply:
                    self.events.append(reply)
            chunk = os.read(self._r, 1 << 20)
            if not chunk:
                raise RuntimeError("Chromium closed the DevTools pipe")
            self._buf += chunk
        raise TimeoutError(f"{method}: no reply in {timeout_s} s")

    def close(self) -> None:
        try:
            self.call("Browser.close", timeout_s=5)
        except Exception:
            pass
        stop_group(self.proc)


def render(
    rrd: Path,
    png: Path,
    width: int,
    height: int,
    min_wait_s: float,
    max_wait_s: float,
    keep: Path | None = None,
    colors: int = 0,
) -> None:
    web_port, grpc_port = free_port(), free_port()
    server = subprocess.Popen(
        [
            find_rerun(),
            "--serve-web",
            str(rrd),
            "--bind",
            "127.0.0.1",
            "--web-viewer-port",
            str(web_port),
            "--port",
            str(grpc_port),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        # Its own process group: the `rerun` launcher runs the viewer binary as a child,
        # which terminating the launcher alone would leave behind.
        start_new_session=True,
    )
    profile = tempfile.mkdtemp(prefix="render_rrd_")
    tools = None
    try:
        viewer = f"http://127.0.0.1:{web_port}"
        for _ in range(100):
            try:
                urllib.request.urlopen(viewer, timeout=1).close()
                break
            except OSError:
                time.sleep(0.2)
        else:
            raise RuntimeError("the rerun web viewer did not start")
        url = viewer + "/?url=" + urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc_port}/proxy", safe="")
        flags = [
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu-sandbox",
            "--no-first-run",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--ignore-gpu-blocklist",
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            "about:blank",
        ]
        chrome_log = open(Path(profile) / "chromium.log", "wb")
        tools = DevTools(find_chromium(), flags, chrome_log)
        target = tools.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = tools.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        tools.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False},
            session,
        )
        # No internet here: let the page's web-font requests fail at once instead of hanging.
        tools.call("Network.enable", {}, session)
        tools.call(
            "Network.setBlockedURLs", {"urls": ["*fonts.googleapis.com*", "*fonts.gstatic.com*"]}, session
        )
        tools.call("Page.enable", {}, session)
        tools.call("Page.navigate", {"url": url}, session)
        start = time.monotonic()
        last = None
        n_shots = 0
        time.sleep(min_wait_s)
        while True:
            shot = tools.call("Page.captureScreenshot", {"format": "png"}, session, timeout_s=180)["data"]
            n_shots += 1
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                (keep / f"shot_{n_shots:02d}_{time.monotonic() - start:.0f}s.png").write_bytes(
                    base64.b64decode(shot)
                )
            if shot == last or time.monotonic() - start > max_wait_s:
                break
            last = shot
            time.sleep(4.0)
        png.parent.mkdir(parents=True, exist_ok=True)
        png.write_bytes(base64.b64decode(shot))
        if colors:
            _quantize(png, colors)
        print(f"render_rrd: wrote {png} ({width}x{height}) after {time.monotonic() - start:.0f} s")
    finally:
        if tools is not None:
            tools.close()
        stop_group(server)
        shutil.rmtree(profile, ignore_errors=True)


def _quantize(png: Path, colors: int) -> None:
    """Shrink the file: the viewer's flat colours survive a small palette (needs Pillow)."""
    try:
        from PIL import Image
    except ImportError:
        sys.exit("render_rrd: --colors needs Pillow (pip install pillow)")
    im = Image.open(png).convert("RGB")
    im.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
        png, optimize=True
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rrd", type=Path)
    ap.add_argument("png", type=Path)
    ap.add_argument("--size", default="1600x1000", help="WIDTHxHEIGHT in pixels (default 1600x1000)")
    ap.add_argument(
        "--min-wait", type=float, default=25.0, help="seconds before the first capture (default 25)"
    )
    ap.add_argument(
        "--max-wait", type=float, default=120.0, help="give up waiting for a still page (default 120)"
    )
    ap.add_argument("--keep-shots", type=Path, default=None, help="also save every capture in this folder")
    ap.add_argument(
        "--colors", type=int, default=0, help="reduce the PNG to this many colours (needs Pillow)"
    )
    a = ap.parse_args()
    if not a.rrd.is_file():
        sys.exit(f"render_rrd: {a.rrd}: no such file")
    w, h = (int(v) for v in a.size.lower().split("x"))
    render(a.rrd, a.png, w, h, a.min_wait, a.max_wait, a.keep_shots, a.colors)


if __name__ == "__main__":
    main()
