"""The web viewer shows a recording in a real browser (headless Chromium, software WebGL).

``cbfkit-mj view --web`` serves the viewer and the data on 127.0.0.1; headless Chromium is driven
over the DevTools protocol (a one-shot ``--screenshot`` only captures the loading page) until the
recording is drawn, then the screenshot must be neither blank nor the welcome page: it must show
the human (drawn in orange). Chromium may resolve no host name but 127.0.0.1 (no network).

Needs Debian's ``chromium`` package at /usr/bin/chromium; skipped without it. Slow (the viewer
renders on the CPU through SwiftShader): about 1-3 minutes.
"""

from __future__ import annotations

import base64
import io
import json
import os
import signal
import socket
import struct
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

from cbfkit_mj.hsr.recording import Scene, record_trial
from cbfkit_mj.hsr.recording import cli as recording_cli

CHROMIUM = Path("/usr/bin/chromium")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs /usr/bin/chromium (apt: chromium)"),
]


SCENE = Scene(
    corridor=(-1.0, 6.0, -1.2, 1.3),
    goals=((5.0, 0.2),),
    goal_tolerances=(0.15,),
    human_radii=(0.25,),
    safe_distances=(0.55,),
)


class _Trajectories(NamedTuple):
    t: np.ndarray
    robot: np.ndarray
    human: np.ndarray
    human_est: np.ndarray
    u: np.ndarray
    u_nom: np.ndarray
    h: np.ndarray
    h_names: list[list[str]]
    status: np.ndarray
    slack: np.ndarray
    distance: np.ndarray
    trial_index: np.ndarray


def _trajectories(T: int, dt: float = 0.1) -> _Trajectories:
    """One trial of one robot (``M = 1``) and one person (``H = 1``, so ``O = 1``): the robot
    drives along x at 0.2 m/s, the human walks across its path."""
    t = np.arange(T) * dt
    robot = np.stack([0.2 * t, 0 * t, 0 * t + 0.2, 0 * t], -1)[None, :, None]  # (1, T, 1, 4)
    human = np.stack([3.0 - 0.1 * t, -1.0 + 0.15 * t], -1)[None, :, None]  # (1, T, 1, 2)
    est = np.concatenate([human, np.broadcast_to([-0.1, 0.15], (1, T, 1, 2))], -1)[:, :, None]
    dist = np.linalg.norm(robot[..., :2] + [0.11, 0.0] - human, axis=-1)  # (1, T, M = 1)
    u = np.stack([0 * t, 0.1 * np.sin(t)], -1)[None, :, None]
    return _Trajectories(
        t,
        robot,
        human,
        est,
        u,
        u + 0.1,
        (dist**2 - 0.3)[..., None],
        [["h_ff"]],
        (dist < 1).astype(int),
        np.maximum(0, 1 - dist),
        dist[..., None],  # (1, T, M, O = 1)
        np.array([0]),
    )


class _WebSocket:
    """The few bits of RFC 6455 a DevTools client needs (text frames; client frames masked)."""

    def __init__(self, url: str, timeout: float = 120.0):
        hostport, path = url.removeprefix("ws://").split("/", 1)
        host, port = hostport.rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("DevTools closed the connection during the handshake")
            buf += chunk
        head, self.buf = buf.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise ConnectionError(head.decode(errors="replace"))
        self.next_id = 0

    def _read(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 16)
            if not chunk:
                raise ConnectionError("DevTools closed the connection")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def _send(self, text: str) -> None:
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        if n < 126:
            head = struct.pack(">BB", 0x81, 0x80 | n)
        elif n < 1 << 16:
            head = struct.pack(">BBH", 0x81, 0x80 | 126, n)
        else:
            head = struct.pack(">BBQ", 0x81, 0x80 | 127, n)
        body = np.frombuffer(data, np.uint8) ^ np.resize(np.frombuffer(mask, np.uint8), n)
        self.sock.sendall(head + mask + body.tobytes())

    def _recv(self) -> str:
        message = b""
        while True:
            b0, b1 = self._read(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._read(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._read(8))[0]
            payload = self._read(n)  # the server never masks
            if b0 & 0x0F in (0x9, 0xA):  # ping / pong
                continue
            if b0 & 0x0F == 0x8:
                raise ConnectionError("DevTools closed the connection")
            message += payload
            if b0 & 0x80:
                return message.decode()

    def call(self, method: str, **params):
        self.next_id += 1
        self._send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            reply = json.loads(self._recv())
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def close(self) -> None:
        self.sock.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, "the viewer server exited"
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


def _orange_pixels(rgb: np.ndarray) -> int:
    """Pixels of the human's hue (orange: r >= g >= b, hue 10-35 degrees, saturated, bright)."""
    a = rgb.astype(float) / 255
    r, g, b = a[..., 0], a[..., 1], a[..., 2]
    mx, mn = a.max(-1), a.min(-1)
    sat = (mx - mn) / np.maximum(mx, 1e-6)
    hue_frac = (g - b) / np.maximum(r - b, 1e-6)  # 0 at red, 1 at yellow
    return int(np.sum((sat > 0.5) & (mx > 0.5) & (r >= g) & (g >= b) & (hue_frac < 0.6)))


def _chromium_flags(profile: str) -> list[str]:
    return [
        str(CHROMIUM),
        "--headless=new",
        "--no-sandbox",
        "--no-first-run",
        "--no-default-browser-check",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--metrics-recording-only",
        "--remote-debugging-address=127.0.0.1",
        "--remote-debugging-port=0",
        f"--user-data-dir={profile}",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist",
        "--window-size=1280,800",
        # No network: every host name but loopback fails to resolve.
        "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
        "about:blank",
    ]


def test_web_viewer_draws_the_recording(tmp_path: Path):
    from PIL import Image

    path = tmp_path / "browser.rrd"
    record_trial(_trajectories(T=60), 0, path, scene=SCENE)
    web_port, grpc_port = _free_port(), _free_port()
    env = {
        **os.environ,
        "XDG_CONFIG_HOME": str(tmp_path / "cfg"),
        "XDG_DATA_HOME": str(tmp_path / "data"),
    }
    exe = recording_cli.rerun_executable()
    subprocess.run(
        [exe, "analytics", "disable"], env=env, capture_output=True, check=True, timeout=60
    )
    server = subprocess.Popen(
        recording_cli.viewer_command(
            path, web=True, web_port=web_port, grpc_port=grpc_port, executable=exe
        ),
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    profile = tempfile.mkdtemp(dir=tmp_path)
    chrome = None
    ws = None
    try:
        _wait_port(web_port, server)
        _wait_port(grpc_port, server)
        chrome = subprocess.Popen(
            _chromium_flags(profile),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        active = Path(profile) / "DevToolsActivePort"
        deadline = time.monotonic() + 60
        while not (active.exists() and active.read_text().strip()):
            assert time.monotonic() < deadline and chrome.poll() is None, "Chromium did not start"
            time.sleep(0.1)
        port = int(active.read_text().split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=30) as resp:
            pages = json.load(resp)
        ws = _WebSocket(next(p for p in pages if p["type"] == "page")["webSocketDebuggerUrl"])
        ws.call("Page.enable")
        ws.call("Page.navigate", url=recording_cli.web_url(web_port, grpc_port))
        # Poll until the recording is drawn and the picture has settled.
        previous, rgb, orange = None, None, 0
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            time.sleep(1.5)
            png = base64.b64decode(ws.call("Page.captureScreenshot", format="png")["data"])
            rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
            orange = _orange_pixels(rgb)
            if orange >= 1000 and previous is not None and np.array_equal(rgb, previous):
                break
            previous = rgb
        assert rgb is not None
        Image.fromarray(rgb).save(tmp_path / "viewer.png")
        colours = np.unique(rgb.reshape(-1, 3), axis=0).shape[0]
        assert rgb.std() > 20 and colours > 1000, f"blank screenshot ({colours} colours)"
        assert orange >= 1000, (
            f"the human is not drawn ({orange} orange pixels); see {tmp_path / 'viewer.png'}"
        )
    finally:
        if ws is not None:
            ws.close()
        for proc in (chrome, server):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait(timeout=30)
