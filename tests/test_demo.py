"""``vdamp demo`` as a user runs it: one command, a URL, the services visible on the wire."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
import urllib.request

import pytest
import zenoh

from tests.conftest import Demo, wait_until
from vdamp_dash import demo as demo_cmd
from vdamp_dash import sim_service, wire
from vdamp_dash.live.zenoh_conf import free_tcp_endpoint
from vdamp_dash.safety import SafetyLimits
from vdamp_dash.zenoh_conf import test_config


def test_the_demo_prints_its_url_and_serves_the_page(demo: Demo):
    assert demo.url == f"http://127.0.0.1:{demo.port}"
    assert "device rig1" in demo.text() and "1000 Hz" in demo.text()
    # where Record writes, on the line after the URL
    wait_until(lambda: "recordings:" in demo.text(), what="the recordings line")
    assert f"  recordings: {demo.recordings} (not made yet" in demo.text()
    with urllib.request.urlopen(demo.url, timeout=30) as resp:
        assert resp.status == 200 and b"<html" in resp.read(2000).lower()


def test_its_simulator_and_estimator_are_seen_on_the_wire_like_separate_ones(demo: Demo):
    seen: dict[str, object] = {}
    lock = threading.Lock()

    def on_message(s: zenoh.Sample) -> None:
        key = str(s.key_expr)
        try:
            device, kind, msg = wire.decode_message(key, s.payload.to_bytes())
        except wire.WireError:
            return
        with lock:
            name = f"{kind}:{msg.service}" if kind == "status" else kind
            seen[name] = msg

    with zenoh.open(test_config(connect=demo.endpoint)) as session:
        with session.declare_subscriber("vdamp/**", on_message):
            wait_until(
                lambda: {"sample", "estimate", "status:sim", "status:estimator"} <= set(seen),
                60,
                what="samples, estimates and both services' statuses from outside the demo",
            )
    sample = seen["sample"]
    assert sample.joints == 1 and sample.damping_ref is not None
    assert seen["status:sim"].extra["reference"]["profile"] == "eq31"  # the default reference


def _run(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "vdamp_dash.cli", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_port_in_use_is_a_clear_error(demo: Demo):
    r = _run("demo", "--port", str(demo.port), "--no-multicast", "--listen",
             free_tcp_endpoint())  # fmt: skip
    assert r.returncode == 2
    assert f"port {demo.port} on 127.0.0.1 is already in use" in r.stderr
    assert "--port 0" in r.stderr


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--device", "a/b"], "--device 'a/b'"),
        (["--joints", "0"], "--joints 0"),
        (["--rate", "0"], "--rate 0"),
        (["--window", "100"], "--window 100"),
        (["--port", "70000"], "--port 70000"),
        (["--recordings", __file__], f"--recordings {__file__}: is a file, not a folder"),
    ],
)
def test_bad_flags_are_named(flags, message):
    r = _run("demo", *flags)
    assert r.returncode == 2 and message in r.stderr, r.stderr


def test_help_lists_the_flags():
    r = _run("demo", "--help")
    assert r.returncode == 0
    for flag in ("--device", "--joints", "--rate", "--host", "--port", "--listen", "--connect"):
        assert flag in r.stdout


def _sim_defaults() -> SafetyLimits:
    """What ``vdamp sim`` with no flags limits its references to."""
    parser = argparse.ArgumentParser()
    sim_service.add_arguments(parser)
    args = parser.parse_args([])
    return sim_service.limits_from_args(args, sim_service.reference_from_args(args))


def test_its_simulator_has_vdamp_sims_envelope_and_drops_samples():
    parser = argparse.ArgumentParser()
    demo_cmd.add_arguments(parser)
    with zenoh.open(test_config()) as session:
        sim = demo_cmd.simulator(session, parser.parse_args([]))
    assert sim.limits == _sim_defaults() != SafetyLimits.wire_only()
    assert sim.congestion_control == zenoh.CongestionControl.DROP


def test_its_simulator_refuses_a_reference_outside_vdamp_sims_range(demo: Demo):
    """A reference within the wire's [0, 100] but outside ``vdamp sim``'s default range is
    refused and counted, as ``vdamp sim`` refuses it; the status says the limits."""
    lock = threading.Lock()
    statuses: list[wire.Status] = []

    def on_status(s: zenoh.Sample) -> None:
        st = wire.decode_message(str(s.key_expr), s.payload.to_bytes())[2]
        if st.service == "sim":
            with lock:
                statuses.append(st)

    def last() -> wire.Status | None:
        with lock:
            return statuses[-1] if statuses else None

    limits = _sim_defaults()
    too_high = limits.damping_range[1] + 30.0
    with zenoh.open(test_config(connect=demo.endpoint)) as session:
        with session.declare_subscriber(wire.status_key("rig1"), on_status):
            first = wait_until(last, 60, what="the demo's simulator's status")
            assert first.extra["limits"] == limits.to_dict()
            before = first.counts["references_rejected"]
            ref = json.dumps({"v": 1, "profile": "constant", "value": too_high})

            def refused() -> bool:
                session.put(wire.reference_key("rig1"), ref, encoding=wire.ENCODING)
                st = last()
                return st is not None and st.counts["references_rejected"] > before

            wait_until(refused, 60, interval=0.5, what="the refusal in the sim's status")
    st = last()
    assert f"reaches {too_high:g} N m s/rad, outside this device's range" in st.last_error
    assert st.extra["reference"]["profile"] == "eq31"  # still its own
