"""The web page's flags (``--host``, ``--port``, ``--token``, ...), their defaults and checks.

Apart from :mod:`vdamp_dash.dashboard.app` (which imports viser, a second or more) so that
``vdamp demo`` and ``vdamp ros-bridge`` parse and check them, and say what is wrong with one,
before they load the dashboard; :mod:`~vdamp_dash.dashboard.app` re-exports them.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import socket

from vdamp_dash.dashboard.access import check_origin, check_token
from vdamp_dash.errors import CliError

#: chart refreshes per second, at most (the live feed ingests as often: see ``_refresh_loop``)
REFRESH_HZ = 25.0
#: 3D view updates per second (a browser without a GPU renders WebGL in software, slowly)
SCENE_HZ = 20.0
#: points per chart series at most
MAX_POINTS = 1000
#: the charts' window at start, s
WINDOW_S = 10.0
#: the charts' window, s: the shortest and the longest (``--window`` and the page's slider)
WINDOW_MIN_S, WINDOW_MAX_S = 2.0, 60.0
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
#: what each command that serves the page prints just before its URL (tests and benches find
#: the URL by it)
URL_LINE = {
    "demo": "vdamp demo: dashboard at ",
    "dash": "vdamp dash: open ",
    "ros-bridge": "vdamp ros-bridge: dashboard at ",
}


def check_port_free(host: str, port: int) -> None:
    """Raise :class:`CliError` if ``host:port`` cannot be bound (another server has it, or the
    host is not an address of this machine). Port 0 (any free port) checks the host: viser,
    given a host it cannot listen on, waits for its server thread for ever."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise CliError(f"--host {host}: {exc.strerror}") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(addr)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise CliError(
                    f"port {port} on {host} is already in use (another dashboard?); "
                    "choose another with --port N, or --port 0 for any free port"
                ) from None
            raise CliError(f"cannot listen on {host}:{port}: {exc.strerror}") from None


def add_web_arguments(parser: argparse.ArgumentParser) -> None:
    """``--host``, ``--port``, ``--token``, ``--allow-origin``, ``--refresh``, ``--scene-hz``,
    ``--max-points``, ``--window``, ``--recordings``."""
    g = parser.add_argument_group("web page")
    g.add_argument(
        "--host",
        default=DEFAULT_HOST,
        help=f"address to serve on (default {DEFAULT_HOST}, this machine only; 0.0.0.0 serves "
        "every interface, and then only the URL with the token printed at start opens it: see "
        "docs/security.md)",
    )
    g.add_argument(
        "--token",
        default=None,
        metavar="TOKEN",
        help="the credential every request must carry (default: a random one when --host is "
        "not loopback, none on loopback); at least 16 of a-z A-Z 0-9 -_.~",
    )
    g.add_argument(
        "--allow-origin",
        action="append",
        default=[],
        metavar="ORIGIN",
        help="a WebSocket Origin let in besides the dashboard's own address, e.g. "
        "https://dash.example.org behind a reverse proxy (repeatable)",
    )
    g.add_argument(
        "--port",
        type=int,
        default=DEFAULT_PORT,
        help=f"TCP port of the web page (default {DEFAULT_PORT}; 0 picks a free one)",
    )
    g.add_argument(
        "--refresh",
        type=float,
        default=REFRESH_HZ,
        metavar="HZ",
        help=f"chart refreshes per second (default {REFRESH_HZ:g})",
    )
    g.add_argument(
        "--scene-hz",
        type=float,
        default=SCENE_HZ,
        metavar="HZ",
        help=f"3D view updates per second (default {SCENE_HZ:g})",
    )
    g.add_argument(
        "--max-points",
        type=int,
        default=MAX_POINTS,
        metavar="N",
        help=f"points per chart series at most (default {MAX_POINTS})",
    )
    g.add_argument(
        "--window",
        type=float,
        default=WINDOW_S,
        metavar="S",
        help=f"initial chart window, {WINDOW_MIN_S:g} to {WINDOW_MAX_S:g} s (default {WINDOW_S:g})",
    )
    g.add_argument(
        "--recordings",
        default=None,
        metavar="DIR",
        help="recordings folder (default $VDAMP_RECORDINGS or ./recordings)",
    )


def recordings_note(args: argparse.Namespace) -> str:
    """Where the Record button and uploads write and the session browser looks, for the start
    message: ``"recordings: ./recordings (not made yet: the first recording or upload makes
    it)"``."""
    from vdamp_dash.recording.recorder import recordings_folder

    folder = recordings_folder(args.recordings)
    note = f"recordings: {folder}"
    if not os.path.exists(folder):
        note += " (not made yet: the first recording or upload makes it)"
    return note


def check_web_arguments(args: argparse.Namespace) -> None:
    from vdamp_dash.recording.recorder import check_folder

    check_folder(args.recordings, "--recordings")
    for origin in args.allow_origin:
        try:
            check_origin(origin)
        except ValueError as exc:
            raise CliError(f"--allow-origin {exc}") from None
    if args.token is not None:
        try:
            check_token(args.token)
        except ValueError as exc:
            raise CliError(f"--token: {exc}") from None
    if not 0 <= args.port <= 65535:
        raise CliError(f"--port {args.port}: must be in 0..65535")
    if not (math.isfinite(args.refresh) and 1.0 <= args.refresh <= 60.0):
        raise CliError(f"--refresh {args.refresh}: must be in [1, 60] Hz")
    if not (math.isfinite(args.scene_hz) and 0.5 <= args.scene_hz <= 60.0):
        raise CliError(f"--scene-hz {args.scene_hz}: must be in [0.5, 60] Hz")
    if not 100 <= args.max_points <= 100_000:
        raise CliError(f"--max-points {args.max_points}: must be in [100, 100000]")
    if not (math.isfinite(args.window) and WINDOW_MIN_S <= args.window <= WINDOW_MAX_S):
        raise CliError(f"--window {args.window}: must be in [{WINDOW_MIN_S:g}, {WINDOW_MAX_S:g}] s")
