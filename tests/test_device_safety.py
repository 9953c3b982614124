"""The device's safety envelope end to end (docs/safety.md): ``vdamp sim`` in its own process
over real loopback Zenoh (multicast off, free ports), references sent by a hub session.

Every bound is checked in the samples' own terms (``seq`` and ``stamp_ns``), never wall time.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from tests.test_services_util import (
    TIMEOUT,
    Vdamp,
    Watch,
    frozen,
    hub,
    peer,
    status_of,
    wait_subscribed,
)
from vdamp_dash import wire
from vdamp_dash.publisher import DevicePublisher

pytestmark = pytest.mark.slow

RATE = 500.0


def ref(value: float, **fields) -> bytes:
    return json.dumps({"profile": "constant", "value": value, **fields}).encode()


def start_sim(ep: str, device: str, *flags: str) -> Vdamp:
    return Vdamp(
        ep, "sim", "--device", device, "--rate", str(RATE), "--log-level", "warning", *flags
    )


def ready(h: zenoh.Session, device: str, samples: Watch) -> None:
    wait_subscribed(h, wire.reference_key(device))
    samples.wait_for(lambda m: True, what="a first sample")


def damping_after(samples: Watch, seq: int) -> list[float]:
    return [m.damping_ref[0] for m in samples.messages if m.seq >= seq]


def test_an_out_of_range_reference_is_refused_counted_and_changes_nothing():
    with hub() as (h, ep), start_sim(ep, "sf1", "--damping-range", "1", "10") as sim:
        samples = Watch(h, wire.sample_key("sf1"))
        statuses = Watch(h, wire.status_key("sf1"))
        ready(h, "sf1", samples)
        h.put(wire.reference_key("sf1"), ref(15.0))
        st = statuses.wait_for(status_of("sim", references_rejected=1), what="the refusal")
        assert "outside this device's range [1, 10] (--damping-range)" in st.last_error
        assert st.extra["limits"]["damping_range"] == [1.0, 10.0]
        assert st.extra["reference"] == {"profile": "constant", "value": 3.0}
        until = samples.messages[-1].seq + 100
        samples.wait_for(lambda m: m.seq > until, what="100 samples more")
        assert set(damping_after(samples, 0)) == {3.0}
        assert sim.running()


def test_a_step_is_followed_no_faster_than_max_slew():
    with hub() as (h, ep), start_sim(ep, "sf2", "--max-slew", "10") as sim:
        samples = Watch(h, wire.sample_key("sf2"))
        ready(h, "sf2", samples)
        h.put(wire.reference_key("sf2"), ref(8.0))
        samples.wait_for(lambda m: m.damping_ref[0] == 8.0, what="damping_ref 8")
        ms = sorted((m for m in samples.messages), key=lambda m: m.seq)
        assert sim.running()
    seq = np.array([m.seq for m in ms])
    stamp_ns = np.array([m.stamp_ns for m in ms], dtype=np.int64)
    d = np.array([m.damping_ref[0] for m in ms])
    moving = np.flatnonzero((d > 3.0) & (d < 8.0))
    assert len(moving) > 0, "no sample on the ramp"
    # between any two samples received, the change is at most 10 per second of their stamps
    # (and 10 / rate per seq step: the same thing, the stamps are on the sample clock)
    dd, dt, dk = np.abs(np.diff(d)), np.diff(stamp_ns) / 1e9, np.diff(seq)
    assert np.all(dd <= 10.0 * dt + 1e-9), (dd / dt).max()
    assert np.all(dd <= 10.0 / RATE * dk + 1e-9)
    # the step of 5 took 0.5 s of samples: the first sample at 8 is that far after the last at 3
    last3 = stamp_ns[np.flatnonzero(d == 3.0).max()]
    first8 = stamp_ns[np.flatnonzero(d == 8.0).min()]
    assert (first8 - last3) / 1e9 >= 0.5 - 2 / RATE


def test_a_flood_is_refused_the_samples_go_on_and_the_operator_is_followed():
    """500 anonymous references in about a second; halfway, the operator's, leased: it passes
    (the flood spends only its own budget), then holds control, so the rest of the flood is
    refused and the device follows the operator to the end."""
    with hub() as (h, ep), start_sim(ep, "sf3", "--max-reference-rate", "10") as sim:
        samples = Watch(h, wire.sample_key("sf3"))
        statuses = Watch(h, wire.status_key("sf3"))
        ready(h, "sf3", samples)
        key = wire.reference_key("sf3")
        seq0 = samples.messages[-1].seq
        for k in range(500):  # about a second of 0 and 20 in turn
            h.put(key, ref(20.0 * (k % 2)))
            if k == 250:
                h.put(key, ref(7.0, lease_s=10.0, owner="operator"))
            time.sleep(0.002)
        seq1 = samples.messages[-1].seq
        at7 = samples.wait_for(lambda m: m.damping_ref[0] == 7.0, what="the operator's 7")
        st = statuses.wait_for(status_of("sim", references_rejected=250), what="the refusals")
        until = samples.messages[-1].seq + 50
        samples.wait_for(lambda m: m.seq > until, what="50 samples more")
        assert sim.running()
    assert st.counts["references"] < 250  # mostly refused
    assert st.extra["owner"] == "operator"
    assert seq1 > seq0  # samples kept coming during the flood
    assert set(damping_after(samples, at7.seq)) == {7.0}  # nothing of the flood after it


def test_an_unrenewed_lease_returns_the_device_to_its_start_profile():
    flags = ("--profile", "constant", "--value", "2")
    with hub() as (h, ep), start_sim(ep, "sf4", *flags) as sim:
        samples = Watch(h, wire.sample_key("sf4"))
        statuses = Watch(h, wire.status_key("sf4"))
        ready(h, "sf4", samples)
        h.put(wire.reference_key("sf4"), ref(6.0, lease_s=1.0, owner="a"))
        at6 = samples.wait_for(lambda m: m.damping_ref[0] == 6.0, what="damping_ref 6")
        back = samples.wait_for(lambda m: m.seq > at6.seq and m.damping_ref[0] == 2.0, what="2")
        st = statuses.wait_for(status_of("sim", leases_expired=1), what="the lease's end")
        assert sim.running()
    assert st.extra["control"] == "lease ran out: back to the start profile"
    assert st.extra["owner"] is None and st.extra["lease_left_s"] is None
    # it held for its second (less the ramp of 4 at the default slew of 20/s: 0.2 s)
    assert (back.stamp_ns - at6.stamp_ns) / 1e9 >= 1.0 - 0.2 - 2 / RATE


def test_a_second_owner_is_refused_while_the_first_renews_unless_it_takes():
    with hub() as (h, ep), start_sim(ep, "sf5") as sim:
        samples = Watch(h, wire.sample_key("sf5"))
        statuses = Watch(h, wire.status_key("sf5"))
        ready(h, "sf5", samples)
        key = wire.reference_key("sf5")
        stop = threading.Event()

        def renew() -> None:
            while not stop.wait(0.3):
                h.put(key, ref(5.0, lease_s=1.5, owner="first"))

        h.put(key, ref(5.0, lease_s=1.5, owner="first"))
        samples.wait_for(lambda m: m.damping_ref[0] == 5.0, what="the first owner's 5")
        renewer = threading.Thread(target=renew, daemon=True)
        renewer.start()
        try:
            h.put(key, ref(9.0, lease_s=1.0, owner="second"))
            st = statuses.wait_for(status_of("sim", references_rejected=1), what="the refusal")
            assert "owner: control is held by 'first'" in st.last_error
            assert st.extra["owner"] == "first" and 0 < st.extra["lease_left_s"] <= 1.5
            time.sleep(1.0)
            assert max(damping_after(samples, 0)) == 5.0  # never moved towards 9
            # (a lease long enough that the status saying so is not overtaken by its end)
            h.put(key, ref(9.0, lease_s=10.0, owner="second", take=True))
            taken = statuses.wait_for(status_of("sim", controls_taken=1), what="the take-over")
            samples.wait_for(lambda m: m.damping_ref[0] == 9.0, what="the second owner's 9")
        finally:
            stop.set()
            renewer.join()
        assert sim.running()
    assert taken.extra["control"] == "control taken by 'second' from 'first'"


def test_replay_publishes_no_references_by_default(tmp_path):
    from tests.test_record_fixtures import session_messages, write_session

    path = tmp_path / "with-refs.mcap"
    s = session_messages(duration=1.0, joints=1, seed=1, record_from=0.2)
    write_session(path, s)
    recorded = {t for t, _, _ in s.messages}
    assert wire.reference_key("rig1") in recorded
    got: list[str] = []
    with hub() as (h, ep):
        sub = h.declare_subscriber("vdamp/**", lambda x: got.append(str(x.key_expr)))
        for extra, refs in (((), 0), (("--with-control",), 1)):
            got.clear()
            proc = subprocess.run(
                [sys.executable, "-m", "vdamp_dash.cli", "replay", str(path), "--speed", "0"]
                + ["--no-progress", "--connect", ep, "--no-multicast", *extra],
                capture_output=True,
                text=True,
                timeout=120,
            )
            assert proc.returncode == 0, proc.stderr
            time.sleep(0.5)
            assert wire.sample_key("rig1") in got
            assert (wire.reference_key("rig1") in got) == bool(refs), proc.stderr
            if not refs:
                assert "not replayed: a control message" in proc.stderr
        sub.undeclare()


_READER = (
    "import sys, time, zenoh\n"
    "from vdamp_dash.zenoh_conf import test_config\n"
    "s = zenoh.open(test_config(connect=sys.argv[1], listen='tcp/127.0.0.1:0'))\n"
    "sub = s.declare_subscriber('vdamp/sf7/sample', lambda x: None)\n"
    "print('ready', flush=True)\n"
    "time.sleep(600)\n"
)


def _publish_with_a_stopped_reader(
    congestion: zenoh.CongestionControl | None, seconds: float, until_blocked: bool = False
) -> tuple[float, float]:
    """256-joint samples published for ``seconds`` while the only subscriber, another process,
    is stopped with SIGSTOP (its queues fill within the first second or two); with
    ``until_blocked``, only until the first publish() that took 1 s or more. Returns the longest
    publish() and when the longest one began, in s from the stop."""
    J = wire.MAX_JOINTS
    more = {} if congestion is None else {"congestion_control": congestion}
    with hub() as (h, ep), peer(ep) as s:
        reader = subprocess.Popen(
            [sys.executable, "-c", _READER, ep], stdout=subprocess.PIPE, text=True
        )
        try:
            assert reader.stdout.readline().strip() == "ready"
            with DevicePublisher(s, "sf7", J, status_period=None, **more) as pub:
                assert pub.wait_for_subscriber(TIMEOUT)
                x = np.linspace(-1, 1, J)
                longest, began, n = 0.0, 0.0, 0
                with frozen(reader.pid):
                    start = time.monotonic()
                    while time.monotonic() < start + seconds:
                        t0 = time.monotonic()
                        pub.publish(x, x, x)
                        took = time.monotonic() - t0
                        if took > longest:
                            longest, began = took, t0 - start
                        n += 1
                        if until_blocked and took >= 1.0:
                            break
        finally:
            reader.kill()
            reader.wait()
    print(f"{congestion or 'default'}: {n} samples, the longest publish() {longest:.3f} s")
    return longest, began


def test_a_stopped_subscriber_does_not_hold_up_publish():
    """The device's default (DROP) never waits for a subscriber that stopped reading. The control
    experiment, BLOCK, shows that the set-up does fill the queues: a publish() then waits for
    seconds (Zenoh's 5 s timeout); DROP is given twice as long as BLOCK took to get there."""
    blocked, filled = _publish_with_a_stopped_reader(
        zenoh.CongestionControl.BLOCK, 20.0, until_blocked=True
    )
    assert blocked >= 1.0
    longest, _ = _publish_with_a_stopped_reader(None, max(2.0 * filled, 3.0))
    assert longest < 2.5  # well before the 5 s timeout
