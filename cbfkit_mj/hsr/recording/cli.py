"""``cbfkit-mj view FILE.rrd``: show a recording written by ``--rerun`` or
:mod:`cbfkit_mj.hsr.recording`.

``view`` opens the native Rerun viewer when a display is available; otherwise (or with
``--web``) it serves the web viewer and the recording over gRPC, both bound to ``127.0.0.1``
only (the ``rerun`` CLI binds ``0.0.0.0`` by default: we always pass ``--bind 127.0.0.1``).
Reach a remote machine's viewer through an SSH tunnel (``ssh -L 9090:127.0.0.1:9090 -L
9876:127.0.0.1:9876 host``).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cbfkit_mj.cli.args import UsageError

LOOPBACK = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876


def display_available(env: Mapping[str, str] | None = None, platform: str | None = None) -> bool:
    """Whether a native window can open: always on macOS/Windows, else needs X11 or Wayland."""
    env = os.environ if env is None else env
    platform = sys.platform if platform is None else platform
    if platform == "darwin" or platform.startswith("win"):
        return True
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY"))


def rerun_executable() -> str:
    """Path of the ``rerun`` binary bundled with ``rerun-sdk`` (``RERUN_CLI_PATH`` overrides)."""
    if "RERUN_CLI_PATH" in os.environ:
        return os.environ["RERUN_CLI_PATH"]
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise UsageError("the Rerun viewer is not installed (pip install rerun-sdk)")
    folder = Path(spec.origin).parent
    suffix = ".exe" if sys.platform.startswith("win") else ""
    if sys.platform == "darwin" and (folder / "Rerun.app/Contents/MacOS/Rerun").exists():
        return str(folder / "Rerun.app/Contents/MacOS/Rerun")
    exe = folder / f"rerun{suffix}"
    if not exe.exists():
        raise UsageError(f"the Rerun viewer binary is missing: {exe}")
    return str(exe)


def viewer_command(
    path: str | os.PathLike,
    *,
    web: bool,
    web_port: int = DEFAULT_WEB_PORT,
    grpc_port: int = DEFAULT_GRPC_PORT,
    executable: str = "rerun",
) -> list[str]:
    """The ``rerun`` command line that shows ``path``: native viewer, or (``web``) the web viewer
    served on ``127.0.0.1:web_port`` with the data on ``127.0.0.1:grpc_port``. Every server it
    starts is bound to loopback. A port of 0 picks a free one."""
    cmd = [executable, "--bind", LOOPBACK]
    if web:
        cmd += ["--web-viewer", "--web-viewer-port", str(web_port), "--port", str(grpc_port)]
    return cmd + [str(path)]


def web_url(web_port: int, grpc_port: int) -> str:
    """Where the web viewer started by ``viewer_command(..., web=True)`` is reached."""
    return (
        f"http://{LOOPBACK}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{LOOPBACK}%3A{grpc_port}%2Fproxy"
    )


def _port(text: str) -> int:
    try:
        p = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer port, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"must be in [0, 65535], got {p}")
    return p


def _check_recording(path: Path) -> None:
    if not path.is_file():
        raise UsageError(f"FILE.rrd not found: {str(path)!r}")
    from rerun.chunk import RrdReader

    try:
        recordings = RrdReader(path).recordings()
    except Exception as exc:  # the reader raises several error types on a bad file
        raise UsageError(f"not a Rerun recording: {str(path)!r} ({exc})") from None
    if not recordings:
        raise UsageError(f"no recording inside {str(path)!r}")


def _view(args: argparse.Namespace) -> int:
    path = Path(args.file)
    _check_recording(path)
    web = bool(args.web) or not display_available()
    cmd = viewer_command(
        path,
        web=web,
        web_port=args.web_port,
        grpc_port=args.grpc_port,
        executable=rerun_executable(),
    )
    if args.print_command:
        print(" ".join(cmd))
        return 0
    if web:
        where = (
            web_url(args.web_port, args.grpc_port)
            if args.web_port and args.grpc_port
            else f"http://{LOOPBACK}:<port> (printed by rerun below)"
        )
        print(
            f"cbfkit-mj: serving the web viewer on {where} (loopback only; Ctrl-C stops)",
            file=sys.stderr,
            flush=True,
        )
    try:
        return subprocess.call(cmd)
    except KeyboardInterrupt:
        return 130


def register(subparsers: Any) -> None:
    """Add ``view`` to the ``cbfkit-mj`` command line."""
    p = subparsers.add_parser(
        "view",
        help="open a Rerun recording (.rrd) in the viewer",
        description="Open FILE.rrd in the native Rerun viewer if a display is available, else "
        "serve the web viewer on 127.0.0.1 (never on other interfaces).",
    )
    p.add_argument("file", metavar="FILE.rrd", help="recording written by --rerun")
    p.add_argument(
        "--web", action="store_true", help="serve the web viewer even when a display is available"
    )
    p.add_argument(
        "--web-port",
        type=_port,
        default=DEFAULT_WEB_PORT,
        help=f"HTTP port of the web viewer on 127.0.0.1 (default {DEFAULT_WEB_PORT})",
    )
    p.add_argument(
        "--grpc-port",
        type=_port,
        default=DEFAULT_GRPC_PORT,
        help=f"gRPC port of the data server on 127.0.0.1 (default {DEFAULT_GRPC_PORT})",
    )
    p.add_argument(
        "--print-command",
        action="store_true",
        help="print the rerun command line instead of running it",
    )
    p.set_defaults(func=_view)
