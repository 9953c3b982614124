"""Zenoh configuration shared by every ``vdamp`` command: flags to :class:`zenoh.Config`.

Every command that talks on Zenoh calls :func:`add_zenoh_arguments` on its parser and opens its
session with :func:`open_session`::

    with open_session(args) as session:
        ...

Defaults are safe: with no flags a process is a peer that listens only on
``tcp/127.0.0.1:0`` (a free port on loopback; zenoh's own default is every interface) and scouts
by multicast on the loopback interface only (:data:`LOOPBACK_SCOUTING`: zenoh's own default is
the first network interface, where a default peer found a peer of another address and connected
out to it), with a peer's gossip scouting off unless it connects somewhere. So processes on one machine
find each other with no configuration, and none connects to, or accepts a connection from,
another host. For several machines, use ``vdamp secure init`` and ``vdamp router`` (TLS with
client certificates and access control: ``docs/security.md``).

Precedence: flags override ``--zenoh-config FILE``, which overrides these defaults. Relative
certificate paths in a config file (``transport/link/tls/...``) are taken from the file's folder.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import sys
import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import zenoh

from vdamp_dash.errors import CliError

MODES = ("peer", "client", "router")
#: where a peer listens when neither a flag nor the config file says
DEFAULT_LISTEN = "tcp/127.0.0.1:0"
#: where a router listens when neither a flag nor the config file says
DEFAULT_ROUTER_LISTEN = "tcp/127.0.0.1:7447"
#: protocols whose address is ``host:port``
_HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_ENDPOINT_RE = re.compile(r"(?P<proto>[a-z][a-z0-9+-]*)/(?P<addr>[^?#]+)(?P<rest>[?#].*)?")
_HOST_PORT_RE = re.compile(r"(?P<host>\[[0-9A-Fa-f:.%\w]+\]|[^:\[\]/]+):(?P<port>\d{1,5})")
# zenoh appends "at /path/to/file.rs:123." to its errors; users need the first part only
_RUST_LOCATION_RE = re.compile(r"\s+at \S+\.rs:\d+\.?")
#: zenoh's own listen default (every interface), which a config file that says nothing keeps
_ZENOH_DEFAULT_LISTEN = zenoh.Config().get_json("listen/endpoints")
#: multicast scouting where neither a flag nor the config file says: the loopback interface
#: (named by its address, which zenoh accepts on every system) and a time-to-live of 0, so the
#: scouting packets never leave the machine; the group is zenoh's own (a zenoh device on this
#: machine that scouts finds the vdamp processes)
LOOPBACK_SCOUTING: dict[str, object] = {"interface": "127.0.0.1", "ttl": 0}
#: the certificate and key paths of ``transport/link/tls``, taken from the config file's folder
#: when relative
TLS_PATH_KEYS = (
    "root_ca_certificate",
    "listen_certificate",
    "listen_private_key",
    "connect_certificate",
    "connect_private_key",
)


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--mode``, ``--connect``, ``--listen``, ``--zenoh-config`` and ``--no-multicast``.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The parser of a ``vdamp`` subcommand; the flags go in their own argument group.
    """
    group = parser.add_argument_group(
        "zenoh",
        "How this process joins the Zenoh network. With no flags it listens on loopback only "
        "and finds the other vdamp processes on this machine by multicast scouting on the "
        "loopback interface; it talks to no other host. "
        "Flags override --zenoh-config.",
    )
    group.add_argument(
        "--mode",
        choices=MODES,
        default=None,
        help="zenoh mode (default: peer, or the mode of --zenoh-config)",
    )
    group.add_argument(
        "--connect",
        metavar="EP",
        action="append",
        default=[],
        help="endpoint to connect to, e.g. tcp/192.168.1.10:7447 (repeatable)",
    )
    group.add_argument(
        "--listen",
        metavar="EP",
        action="append",
        default=[],
        help=f"endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable; default {DEFAULT_LISTEN}, "
        f"and {DEFAULT_ROUTER_LISTEN} for a router)",
    )
    group.add_argument(
        "--zenoh-config",
        metavar="FILE",
        default=None,
        help="zenoh configuration file (.json5, .json or .yaml), loaded first",
    )
    group.add_argument(
        "--no-multicast",
        action="store_true",
        help="turn multicast scouting off (closed set-ups, tests); then use --connect/--listen",
    )


def check_endpoint(endpoint: str, flag: str) -> str:
    """Return ``endpoint`` if it looks like a zenoh endpoint, else raise :class:`CliError`.

    An endpoint is ``<protocol>/<address>[?<metadata>][#<config>]``; for tcp, udp, tls, quic and
    ws the address is ``host:port`` with a port in 0..65535 (an IPv6 host in brackets).

    Parameters
    ----------
    endpoint : str
        The endpoint, e.g. ``"tcp/127.0.0.1:7447"``.
    flag : str
        The flag it came from, named in the error (``"--connect"``).
    """
    m = _ENDPOINT_RE.fullmatch(endpoint) if isinstance(endpoint, str) else None
    if m is None:
        raise CliError(
            f"{flag} {endpoint!r}: not a zenoh endpoint; expected <protocol>/<address>, "
            "e.g. tcp/192.168.1.10:7447"
        )
    if m["proto"] in _HOST_PORT_PROTOCOLS:
        hp = _HOST_PORT_RE.fullmatch(m["addr"])
        if hp is None:
            raise CliError(
                f"{flag} {endpoint!r}: the address must be host:port, e.g. {m['proto']}/127.0.0.1:7447"
            )
        if int(hp["port"]) > 65535:
            raise CliError(f"{flag} {endpoint!r}: port {hp['port']} is not in 0..65535")
    return endpoint


def _clean(exc: BaseException) -> str:
    return _RUST_LOCATION_RE.sub("", str(exc)).strip()


def _insert(conf: zenoh.Config, key: str, value: object, flag: str) -> None:
    try:
        conf.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise CliError(f"{flag} {value!r}: {_clean(exc)}") from None


def make_config(
    *,
    mode: str | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | os.PathLike[str] | None = None,
    multicast: bool = True,
) -> zenoh.Config:
    """Build a :class:`zenoh.Config` from the values of the zenoh flags.

    Parameters
    ----------
    mode : {"peer", "client", "router"}, optional
        None: the config file's mode, else ``"peer"``.
    connect, listen : sequence of str
        Endpoints; they replace the config file's. With no listen endpoint from either, a peer
        listens on :data:`DEFAULT_LISTEN` and a router on :data:`DEFAULT_ROUTER_LISTEN`; a client
        does not listen.
    config_file : path, optional
        A zenoh configuration file, loaded with :meth:`zenoh.Config.from_file`.
    multicast : bool
        False turns multicast scouting off; True leaves it as the config file has it (zenoh's
        default: on).

    Raises
    ------
    CliError
        An invalid endpoint or mode, or a config file that cannot be read; the message names
        the flag.
    """
    if config_file is not None:
        path = os.fspath(config_file)
        if not os.path.isfile(path):
            raise CliError(f"--zenoh-config {path}: no such file")
        try:
            conf = zenoh.Config.from_file(path)
        except zenoh.ZError as exc:
            raise CliError(f"--zenoh-config {path}: {_clean(exc)}") from None
    else:
        conf = zenoh.Config()
    if mode is None:
        mode = json.loads(conf.get_json("mode")) or "peer"
    if mode not in MODES:
        raise CliError(f"--mode {mode!r}: must be one of {', '.join(MODES)}")
    _insert(conf, "mode", mode, "--mode")

    for endpoint in connect:
        check_endpoint(endpoint, "--connect")
    for endpoint in listen:
        check_endpoint(endpoint, "--listen")
    if connect:
        _insert(conf, "connect/endpoints", list(connect), "--connect")
    if listen:
        if mode == "client":
            raise CliError("--listen: a client does not listen; use --mode peer or router")
        _insert(conf, "listen/endpoints", list(listen), "--listen")
    elif conf.get_json("listen/endpoints") == _ZENOH_DEFAULT_LISTEN:
        # nothing said where to listen: loopback only, never zenoh's all-interfaces default
        default = {"peer": [DEFAULT_LISTEN], "router": [DEFAULT_ROUTER_LISTEN], "client": []}
        _insert(conf, "listen/endpoints", default[mode], "--listen")
    if not multicast:
        conf.insert_json5("scouting/multicast/enabled", "false")
    _loopback_scouting(conf, mode)
    _data_queue(conf)
    if config_file is not None:
        _resolve_tls_paths(conf, os.path.dirname(os.path.abspath(config_file)))
    return conf


def _loopback_scouting(conf: zenoh.Config, mode: str) -> None:
    """Scouting that stays on this machine, for what neither a flag nor the config file set.

    Multicast scouting goes on the loopback interface only (:data:`LOOPBACK_SCOUTING`). A peer's
    gossip scouting is off unless it connects somewhere: a neighbour on this machine that is
    connected to other hosts would otherwise pass on their addresses, and the peer would connect
    out to them. A router keeps it: gossip is how the peers connected to it find each other
    (without it, two peers connected to one router exchanged no data).
    """
    for name, value in LOOPBACK_SCOUTING.items():
        if json.loads(conf.get_json(f"scouting/multicast/{name}")) is None:
            conf.insert_json5(f"scouting/multicast/{name}", json.dumps(value))
    gossip = json.loads(conf.get_json("scouting/gossip/enabled"))
    if mode == "peer" and gossip is None and not json.loads(conf.get_json("connect/endpoints")):
        conf.insert_json5("scouting/gossip/enabled", "false")


#: batches Zenoh's transmission queue holds for data, per link (its default 2; at most 16)
DATA_QUEUE_BATCHES = 16
_ZENOH_DEFAULT_DATA_QUEUE = 2


def _data_queue(conf: zenoh.Config) -> None:
    """A deeper transmission queue for data, where the config file did not set one.

    A sample goes out express (not batched: a batch of its own) with ``DROP``: when the queue's
    batches are all waiting to be sent, Zenoh waits ``wait_before_drop`` (1 ms) and drops it,
    and says nothing. With Zenoh's 2 batches, a sending thread kept off the CPU for a
    millisecond or two (a loaded 2-core machine) dropped samples: 4 of 120,000 in 120 s at
    1 kHz in ``vdamp bench pipeline`` on an idle build VM. 16 batches hold 16 ms of samples at
    1 kHz before a drop, for 16 x 64 KiB of memory per link at most.
    """
    key = "transport/link/tx/queue/size/data"
    if json.loads(conf.get_json(key)) == _ZENOH_DEFAULT_DATA_QUEUE:
        conf.insert_json5(key, json.dumps(DATA_QUEUE_BATCHES))


def _resolve_tls_paths(conf: zenoh.Config, folder: str) -> None:
    for name in TLS_PATH_KEYS:
        path = json.loads(conf.get_json(f"transport/link/tls/{name}"))
        if isinstance(path, str) and path and not os.path.isabs(path):
            conf.insert_json5(f"transport/link/tls/{name}", json.dumps(os.path.join(folder, path)))


def describe(conf: zenoh.Config) -> str:
    """One line: what a process with ``conf`` listens on and whom it talks to.

    For example ``peer: listens on tcp/127.0.0.1:0; connects to nothing; scouting: multicast on
    127.0.0.1 (224.0.0.224:7446, ttl 0), gossip off``.
    """

    def get(key: str) -> object:
        return json.loads(conf.get_json(key))

    mode = get("mode") or "peer"
    listen = get("listen/endpoints")
    if isinstance(listen, dict):
        listen = listen.get(mode, [])
    connect = get("connect/endpoints")
    if isinstance(connect, dict):
        connect = connect.get(mode, [])
    parts = [
        f"listens on {', '.join(listen)}" if listen else "listens on nothing",
        f"connects to {', '.join(connect)}" if connect else "connects to nothing",
    ]
    scouting = []
    if get("scouting/multicast/enabled") is False:
        scouting.append("multicast off")
    else:
        iface = get("scouting/multicast/interface") or "auto"
        address = get("scouting/multicast/address") or "224.0.0.224:7446"
        ttl = get("scouting/multicast/ttl")
        ttl = 1 if ttl is None else ttl
        scouting.append(f"multicast on {iface} ({address}, ttl {ttl})")
    if mode != "client":
        scouting.append("gossip off" if get("scouting/gossip/enabled") is False else "gossip on")
    parts.append("scouting: " + ", ".join(scouting))
    tls = get("transport/link/tls")
    if isinstance(tls, dict) and (tls.get("connect_certificate") or tls.get("listen_certificate")):
        cert = tls.get("connect_certificate") or tls.get("listen_certificate")
        parts.append(f"certificate {cert}" + (" (mTLS)" if tls.get("enable_mtls") else ""))
    if get("access_control/enabled"):
        parts.append("access control on")
    return f"{mode}: " + "; ".join(parts)


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The :class:`zenoh.Config` of parsed :func:`add_zenoh_arguments` flags (see :func:`make_config`)."""
    return make_config(
        mode=getattr(args, "mode", None),
        connect=getattr(args, "connect", None) or (),
        listen=getattr(args, "listen", None) or (),
        config_file=getattr(args, "zenoh_config", None),
        multicast=not getattr(args, "no_multicast", False),
    )


def test_config(
    listen: Sequence[str] | str | None = None,
    connect: Sequence[str] | str | None = None,
    mode: str = "peer",
) -> zenoh.Config:
    """A config for tests: multicast scouting off, loopback only.

    Parameters
    ----------
    listen, connect : str or sequence of str, optional
        Endpoints. With neither, the process listens on :data:`DEFAULT_LISTEN`; with only
        ``connect``, it does not listen.
    mode : str
        Zenoh mode.
    """
    listen = [listen] if isinstance(listen, str) else list(listen or [])
    connect = [connect] if isinstance(connect, str) else list(connect or [])
    conf = make_config(mode=mode, connect=connect, listen=listen, multicast=False)
    if connect and not listen:
        conf.insert_json5("listen/endpoints", "[]")
    return conf


test_config.__test__ = False  # type: ignore[attr-defined]  # not a pytest test


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that is free right now (for tests and benches).

    The port is found by binding port 0 and closing the socket, so another process could take
    it before the caller does; on loopback in a test run that does not happen in practice.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """``tcp/<host>:<port>`` with a port that is free right now (:func:`free_tcp_port`)."""
    return f"tcp/{host}:{free_tcp_port(host)}"


@contextmanager
def open_session(args: argparse.Namespace | zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a zenoh session from parsed flags (or a config) and close it on exit.

    Opened from flags (a command), it first prints one line to stderr: what the process listens
    on and whom it talks to (:func:`describe`).

    Raises
    ------
    CliError
        If the flags are invalid or the session cannot be opened (e.g. the listen port is taken,
        or a client finds no router).
    """
    conf = args if isinstance(args, zenoh.Config) else config_from_args(args)
    if not isinstance(args, zenoh.Config):  # a command: say where it listens and whom it talks to
        print(f"vdamp: zenoh {describe(conf)}", file=sys.stderr, flush=True)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as exc:
        raise CliError(
            f"cannot open the zenoh session: {_clean(exc)} "
            "(check --listen, --connect, --mode and --zenoh-config)"
        ) from None
    try:
        yield session
    finally:
        close_session(session)


#: how long a command waits for its session to close before it exits anyway (s)
CLOSE_TIMEOUT_S = 0.25


def close_session(session: zenoh.Session, timeout: float = CLOSE_TIMEOUT_S) -> bool:
    """Close ``session``, waiting at most ``timeout`` s; False if it did not close in time.

    Zenoh's close says goodbye to every peer over its link and waits for that: a peer that
    does not read (a process stopped with SIGSTOP, a suspended machine, a hung process) held
    it until the link's lease ran out, 7 to 12 s here, and with it the stop of the process.
    The close goes on in a daemon thread; a process that exits meanwhile leaves it to the
    operating system, which closes the sockets.
    """
    done = threading.Event()

    def close() -> None:
        try:
            session.close()
        except zenoh.ZError:
            pass
        finally:
            done.set()

    threading.Thread(target=close, name="vdamp-zenoh-close", daemon=True).start()
    return done.wait(timeout)
