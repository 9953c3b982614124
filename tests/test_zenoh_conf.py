"""Tests of the Zenoh configuration helper, with real sessions on 127.0.0.1."""

from __future__ import annotations

import argparse
import json
import os
import socket
import threading
import time
import uuid

import pytest
import zenoh

from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.zenoh_conf import (
    DEFAULT_LISTEN,
    DEFAULT_ROUTER_LISTEN,
    add_zenoh_arguments,
    check_endpoint,
    config_from_args,
    describe,
    free_tcp_endpoint,
    open_session,
    test_config,
)

TIMEOUT_S = 10.0


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="vdamp test")
    add_zenoh_arguments(parser)
    return parser.parse_args(list(argv))


def get(conf: zenoh.Config, key: str):
    return json.loads(conf.get_json(key))


def deliver(publisher: zenoh.Session, subscriber: zenoh.Session, key: str, payload: bytes):
    """Put ``payload`` from one session until the other receives it; return the sample."""
    got: list[zenoh.Sample] = []
    arrived = threading.Event()

    def on_sample(sample: zenoh.Sample) -> None:
        got.append(sample)
        arrived.set()

    with subscriber.declare_subscriber(key, on_sample):
        deadline = time.monotonic() + TIMEOUT_S
        while not arrived.is_set():
            assert time.monotonic() < deadline, f"nothing arrived on {key} in {TIMEOUT_S} s"
            publisher.put(key, payload, encoding=zenoh.Encoding.APPLICATION_JSON)
            arrived.wait(0.02)
    return got[0]


def unique_device() -> str:
    return f"test-{uuid.uuid4().hex[:12]}"


# --------------------------------------------------------------------------------------------
# Flags
# --------------------------------------------------------------------------------------------


def test_flag_defaults():
    args = parse()
    assert (args.mode, args.connect, args.listen) == (None, [], [])
    assert (args.zenoh_config, args.no_multicast) == (None, False)


def test_flags_are_repeatable():
    args = parse(
        "--mode", "client",
        "--connect", "tcp/10.0.0.1:7447",
        "--connect", "tcp/10.0.0.2:7447",
        "--zenoh-config", "z.json5",
        "--no-multicast",
    )  # fmt: skip
    assert args.mode == "client"
    assert args.connect == ["tcp/10.0.0.1:7447", "tcp/10.0.0.2:7447"]
    assert args.zenoh_config == "z.json5" and args.no_multicast


def test_bad_mode_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit):
        parse("--mode", "bridge")
    assert "--mode" in capsys.readouterr().err


def test_safe_defaults():
    conf = config_from_args(parse())
    assert get(conf, "mode") == "peer"
    assert get(conf, "listen/endpoints") == [DEFAULT_LISTEN] == ["tcp/127.0.0.1:0"]
    assert get(conf, "connect/endpoints") == []
    assert get(conf, "scouting/multicast/enabled") in (None, True)  # zenoh's default: on
    # ... on the loopback interface only, packets that never leave the machine, no gossip
    assert get(conf, "scouting/multicast/interface") == "127.0.0.1"
    assert get(conf, "scouting/multicast/ttl") == 0
    assert get(conf, "scouting/gossip/enabled") is False
    assert describe(conf) == (
        "peer: listens on tcp/127.0.0.1:0; connects to nothing; "
        "scouting: multicast on 127.0.0.1 (224.0.0.224:7446, ttl 0), gossip off"
    )


def test_gossip_is_zenohs_once_a_peer_connects_somewhere_and_in_a_router():
    conf = config_from_args(parse("--connect", "tcp/127.0.0.1:7447"))
    assert get(conf, "scouting/gossip/enabled") is None
    assert get(conf, "scouting/multicast/interface") == "127.0.0.1"
    assert "connects to tcp/127.0.0.1:7447" in describe(conf)
    # a router keeps it with no flags: the peers connected to it find each other by gossip
    assert get(config_from_args(parse("--mode", "router")), "scouting/gossip/enabled") is None


def test_a_config_file_sets_the_scouting_and_its_certificates_are_taken_from_its_folder(tmp_path):
    text = (
        '{scouting: {multicast: {interface: "auto", ttl: 2}, gossip: {enabled: true}},'
        ' transport: {link: {tls: {root_ca_certificate: "ca.pem",'
        ' connect_certificate: "/abs/device.pem", connect_private_key: "keys/device.key"}}}}'
    )
    conf = config_from_args(parse("--zenoh-config", write(tmp_path, "c.json5", text)))
    assert get(conf, "scouting/multicast/interface") == "auto"
    assert get(conf, "scouting/multicast/ttl") == 2
    assert get(conf, "scouting/gossip/enabled") is True
    tls = get(conf, "transport/link/tls")
    assert tls["root_ca_certificate"] == str(tmp_path / "ca.pem")
    assert tls["connect_certificate"] == "/abs/device.pem"
    assert tls["connect_private_key"] == str(tmp_path / "keys" / "device.key")


def test_router_listens_on_loopback_7447_by_default():
    conf = config_from_args(parse("--mode", "router"))
    assert get(conf, "mode") == "router"
    assert get(conf, "listen/endpoints") == [DEFAULT_ROUTER_LISTEN] == ["tcp/127.0.0.1:7447"]


def test_client_does_not_listen():
    conf = config_from_args(parse("--mode", "client", "--connect", "tcp/10.0.0.1:7447"))
    assert get(conf, "listen/endpoints") == []
    assert get(conf, "connect/endpoints") == ["tcp/10.0.0.1:7447"]
    with pytest.raises(CliError, match="^--listen: a client does not listen"):
        config_from_args(parse("--mode", "client", "--listen", "tcp/127.0.0.1:0"))


def test_flags_set_the_config():
    conf = config_from_args(
        parse(
            "--listen",
            "tcp/0.0.0.0:7447",
            "--listen",
            "udp/127.0.0.1:7448",
            "--connect",
            "tcp/[::1]:7447",
            "--connect",
            "tcp/robot.local:7447",
            "--no-multicast",
        )  # fmt: skip
    )
    assert get(conf, "listen/endpoints") == ["tcp/0.0.0.0:7447", "udp/127.0.0.1:7448"]
    assert get(conf, "connect/endpoints") == ["tcp/[::1]:7447", "tcp/robot.local:7447"]
    assert get(conf, "scouting/multicast/enabled") is False


def test_test_config():
    conf = test_config()
    assert get(conf, "scouting/multicast/enabled") is False
    assert get(conf, "listen/endpoints") == [DEFAULT_LISTEN]
    conf = test_config(connect="tcp/127.0.0.1:1234")
    assert get(conf, "listen/endpoints") == []
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:1234"]
    conf = test_config(listen=["tcp/127.0.0.1:1235"], connect=["tcp/127.0.0.1:1234"])
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:1235"]


@pytest.mark.parametrize(
    ("flag", "endpoint", "reason"),
    [
        ("--connect", "foo", "not a zenoh endpoint"),
        ("--connect", "", "not a zenoh endpoint"),
        ("--connect", "127.0.0.1:7447", "not a zenoh endpoint"),
        ("--connect", "tcp/", "not a zenoh endpoint"),
        ("--listen", "tcp/127.0.0.1", "must be host:port"),
        ("--listen", "tcp/127.0.0.1:http", "must be host:port"),
        ("--listen", "udp/:7447", "must be host:port"),
        ("--connect", "tcp/host:70000", "port 70000 is not in 0..65535"),
        ("--connect", "TCP/host:7447", "not a zenoh endpoint"),
    ],
)
def test_bad_endpoints_name_the_flag(flag, endpoint, reason):
    with pytest.raises(CliError) as info:
        config_from_args(parse(flag, endpoint))
    message = str(info.value)
    assert message.startswith(f"{flag} {endpoint!r}: ") and reason in message


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/127.0.0.1:0",
        "tcp/[fe80::1%eth0]:7447",
        "tls/router.example.org:7447",
        "quic/10.0.0.1:7447#iface=eth0",
        "tcp/localhost:7447?prio=1-5",
        "unixsock-stream//tmp/zenoh.sock",
        "serial//dev/ttyUSB0#baudrate=115200",
    ],
)
def test_good_endpoints(endpoint):
    assert check_endpoint(endpoint, "--connect") == endpoint
    conf = config_from_args(parse("--connect", endpoint))
    assert get(conf, "connect/endpoints") == [endpoint]


# --------------------------------------------------------------------------------------------
# Config files
# --------------------------------------------------------------------------------------------


def write(tmp_path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_config_file_is_honoured(tmp_path):
    endpoint = free_tcp_endpoint()
    path = write(
        tmp_path,
        "zenoh.json5",
        f"""{{
          // json5: comments and unquoted keys
          mode: "peer",
          listen: {{ endpoints: ["{endpoint}"] }},
          scouting: {{ multicast: {{ enabled: false }} }},
        }}""",
    )
    conf = config_from_args(parse("--zenoh-config", path))
    assert get(conf, "listen/endpoints") == [endpoint]
    assert get(conf, "scouting/multicast/enabled") is False
    device = unique_device()
    with (
        open_session(parse("--zenoh-config", path)) as listener,
        open_session(parse("--no-multicast", "--connect", endpoint)) as connector,
    ):
        payload = wire.Config({"lambda_min": 0.9}).to_json()
        sample = deliver(connector, listener, wire.config_key(device), payload)
        assert wire.decode_config(sample.payload).params == {"lambda_min": 0.9}


def test_flags_override_the_config_file(tmp_path):
    path = write(
        tmp_path,
        "zenoh.json5",
        '{mode: "client", connect: {endpoints: ["tcp/10.9.9.9:7447"]}, '
        'listen: {endpoints: ["tcp/127.0.0.1:7000"]}}',
    )
    conf = config_from_args(parse("--zenoh-config", path))
    assert get(conf, "mode") == "client"
    assert get(conf, "connect/endpoints") == ["tcp/10.9.9.9:7447"]
    conf = config_from_args(
        parse(
            "--zenoh-config",
            path,
            "--mode",
            "peer",
            "--connect",
            "tcp/127.0.0.1:7001",
            "--listen",
            "tcp/127.0.0.1:7002",
            "--no-multicast",
        )  # fmt: skip
    )
    assert get(conf, "mode") == "peer"
    assert get(conf, "connect/endpoints") == ["tcp/127.0.0.1:7001"]
    assert get(conf, "listen/endpoints") == ["tcp/127.0.0.1:7002"]
    assert get(conf, "scouting/multicast/enabled") is False


def test_a_config_file_that_says_nothing_keeps_the_safe_defaults(tmp_path):
    path = write(tmp_path, "empty.json5", "{}")
    assert get(config_from_args(parse("--zenoh-config", path)), "listen/endpoints") == [
        DEFAULT_LISTEN
    ]
    path = write(tmp_path, "router.json5", '{mode: "router"}')
    conf = config_from_args(parse("--zenoh-config", path))
    assert get(conf, "mode") == "router"
    assert get(conf, "listen/endpoints") == [DEFAULT_ROUTER_LISTEN]


@pytest.mark.parametrize(
    ("name", "text", "reason"),
    [
        ("missing.json5", None, "no such file"),
        ("broken.json5", "{mode: ", "expected"),
        ("unknown.json5", "{bogus_key: 1}", "unknown field `bogus_key`"),
        ("mode.json5", '{mode: "bridge"}', "bridge"),
        ("zenoh.txt", '{mode: "peer"}', "Unsupported file type"),
    ],
)
def test_bad_config_files_name_the_flag(tmp_path, name, text, reason):
    path = str(tmp_path / name) if text is None else write(tmp_path, name, text)
    with pytest.raises(CliError) as info:
        config_from_args(parse("--zenoh-config", path))
    message = str(info.value)
    assert message.startswith(f"--zenoh-config {path}: ") and reason in message
    assert ".rs:" not in message  # zenoh's source locations are stripped


def test_directory_as_config_file(tmp_path):
    with pytest.raises(CliError, match="^--zenoh-config .*: no such file"):
        config_from_args(parse("--zenoh-config", str(tmp_path)))


# --------------------------------------------------------------------------------------------
# Real sessions on loopback, multicast off
# --------------------------------------------------------------------------------------------


def test_a_put_arrives_between_flag_configured_sessions():
    endpoint = free_tcp_endpoint()
    device = unique_device()
    sample_msg = wire.Sample(seq=1, stamp_ns=5, position=[0.1], velocity=[0.2], torque=[0.3])
    with (
        open_session(parse("--no-multicast", "--listen", endpoint)) as listener,
        open_session(parse("--no-multicast", "--connect", endpoint)) as connector,
    ):
        got = deliver(connector, listener, wire.sample_key(device), sample_msg.to_json())
        assert str(got.key_expr) == wire.sample_key(device)
        assert str(got.encoding) == wire.ENCODING
        assert wire.decode_sample(got.payload) == sample_msg
        # and the other way round
        status = wire.Status("estimator", device, 1, os.getpid(), 1.0, {"received": 1}, 0.5)
        got = deliver(listener, connector, wire.status_key(device), status.to_json())
        assert wire.decode_message(got.key_expr, got.payload)[2] == status


def test_a_put_arrives_between_test_configs():
    endpoint = free_tcp_endpoint()
    device = unique_device()
    with (
        open_session(test_config(listen=endpoint)) as a,
        open_session(test_config(connect=endpoint)) as b,
    ):
        payload = wire.Reference.from_dict({"profile": "constant", "value": 4.2}).to_json()
        got = deliver(a, b, wire.reference_key(device), payload)
        assert wire.decode_reference(got.payload).params == {"value": 4.2}


def test_sessions_without_multicast_do_not_find_each_other():
    device = unique_device()
    received = threading.Event()
    with open_session(test_config()) as a, open_session(test_config()) as b:
        with b.declare_subscriber(wire.sample_key(device), lambda s: received.set()):
            for _ in range(10):
                a.put(wire.sample_key(device), b"{}")
            assert not received.wait(0.3)


def test_session_is_closed_on_exit():
    with open_session(test_config()) as session:
        assert not session.is_closed()
    assert session.is_closed()


def test_a_taken_port_is_a_clear_error():
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        with pytest.raises(
            CliError, match="cannot open the zenoh session: .*Address already in use"
        ):
            with open_session(parse("--no-multicast", "--listen", f"tcp/127.0.0.1:{port}")):
                pass


@pytest.mark.skipif(
    bool(os.environ.get("VDAMP_SKIP_MULTICAST")),
    reason="VDAMP_SKIP_MULTICAST is set (no multicast on this network)",
)
def test_default_peers_find_each_other_on_one_machine():
    """With no flags at all, two processes on one machine meet by multicast scouting."""
    device = unique_device()
    with open_session(parse()) as a, open_session(parse()) as b:
        payload = wire.Config(reset=True).to_json()
        assert wire.decode_config(deliver(a, b, wire.config_key(device), payload).payload).reset
