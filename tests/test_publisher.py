"""DevicePublisher, the driver's API, on real Zenoh sessions over loopback (multicast off)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from tests.test_services_util import TIMEOUT, Watch, hub, peer, status_of
from vdamp_dash import wire
from vdamp_dash.publisher import DevicePublisher
from vdamp_dash.safety import SafetyLimits


def _until_received(pub: DevicePublisher, watch: Watch) -> int:
    """Publish until the watcher sees samples (the subscription has propagated)."""
    deadline = time.monotonic() + TIMEOUT
    while not watch.messages:
        assert time.monotonic() < deadline, "no sample arrived"
        pub.publish([0.0, 0.0], [0.0, 0.0], [0.0, 0.0])
        time.sleep(0.01)
    time.sleep(0.1)
    watch.clear()
    return pub.seq


def test_publish_counts_seq_stamps_and_validates():
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/drv1/sample")
        with DevicePublisher(s, "drv1", joints=2, status_period=None) as pub:
            first = _until_received(pub, samples)
            assert pub.publish([0.1, 0.2], [1.0, -1.0], [3.0, -3.0], stamp_ns=123) == first
            # NaN: rejected, counted, its seq used up (the estimator will see a gap)
            assert pub.publish([0.1, 0.2], [np.nan, 1.0], [3.0, -3.0]) is None
            assert pub.counts["rejected"] == 1 and pub.last_error.startswith(
                f"sample {first + 1}: velocity[0]"
            )
            assert pub.publish(np.zeros(2), np.ones(2), np.ones(2), [10.0, 20.0], [3.0, 4.0]) == (
                first + 2
            )
            # a wrong number of joints, a boolean, an out-of-range damping reference
            assert pub.publish([0.0], [0.0], [0.0]) is None
            assert pub.publish([0.0, 0.0], [True, 0.0], [0.0, 0.0]) is None
            assert pub.publish([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], damping_ref=[-1, 0]) is None
            assert pub.counts["rejected"] == 4
            # extra fields go through the wire module and are carried through
            assert pub.publish([0, 0], [1, 1], [2, 2], note="hello", true_torque=[1.5, 2.5]) == (
                first + 6
            )
            last = samples.wait_for(lambda m: m.seq == first + 6)
        got = {m.seq: m for m in samples.messages}
        assert sorted(got) == [first, first + 2, first + 6]
        a, b = got[first], got[first + 2]
        assert a.stamp_ns == 123 and a.joints == 2
        np.testing.assert_array_equal(a.velocity, [1.0, -1.0])
        np.testing.assert_array_equal(b.normal_force, [10.0, 20.0])
        np.testing.assert_array_equal(b.damping_ref, [3.0, 4.0])
        assert abs(b.stamp_ns - time.time_ns()) < 60e9
        assert a.extra["boot"] == b.extra["boot"] == last.extra["boot"] == pub.boot
        assert last.extra["note"] == "hello"
        np.testing.assert_array_equal(last.true_torque, [1.5, 2.5])


def test_strict_publisher_raises_and_scalar_for_one_joint():
    with hub() as (_, ep), peer(ep) as s:
        with DevicePublisher(s, "drv2", joints=1, status_period=None, strict=True) as pub:
            assert pub.publish(0.1, 0.5, 1.5) == 0
            with pytest.raises(wire.WireError, match="torque"):
                pub.publish(0.1, 0.5, float("inf"))
            with pytest.raises(wire.WireError, match="seq"):
                pub.publish(0.1, 0.5, 1.5, seq=3)
            pub.skip(10)
            assert pub.publish(0.1, 0.5, 1.5) == 13  # 1 and 2 were rejected, 3..12 skipped
        with pytest.raises(wire.WireError, match="device"):
            DevicePublisher(s, "bad/name", joints=1)
        with pytest.raises(ValueError, match="joints"):
            DevicePublisher(s, "drv3", joints=0)


def test_references_are_validated_then_given_to_the_driver_and_status_reports():
    got: list[wire.Reference] = []
    arrived = threading.Event()

    def obey(ref: wire.Reference) -> None:
        if ref.profile == "ramp":
            raise ValueError("ramp: this actuator cannot ramp")
        got.append(ref)
        arrived.set()

    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/drv4/status")
        no_lease = SafetyLimits(require_lease=False)  # (leases: tests/test_device_safety.py)
        with DevicePublisher(s, "drv4", joints=2, status_period=0.2, limits=no_lease) as pub:
            pub.on_reference(obey)
            statuses.wait_for(status_of("device"))  # the status reached the hub
            key = wire.reference_key("drv4")
            deadline = time.monotonic() + TIMEOUT
            while not arrived.is_set():  # until the reference subscription has propagated
                assert time.monotonic() < deadline
                h.put(key, wire.Reference("constant", {"value": 4.0}).to_json())
                arrived.wait(0.2)
            for bad in (
                b"{not json",
                b'{"profile": "constant", "value": 500}',
                b'{"profile": "constant", "value": 2, "joint": 5}',
                b'{"profile": "ramp", "start": 1, "end": 2, "duration": 3}',
            ):
                h.put(key, bad)
            h.put(key, wire.Reference("eq31", {}, joint=1).to_json())
            counted = status_of("device", references_rejected=4)
            st = statuses.wait_for(
                lambda m: counted(m) and (m.extra["reference"] or {}).get("profile") == "eq31",
                what="a status with the references counted",
            )
        assert got[-1] == wire.Reference("eq31", {}, joint=1)
        assert all(r.profile in ("constant", "eq31") for r in got)
        assert st.counts["references"] == len(got)
        assert st.extra["reference"] == {"profile": "eq31", "joint": 1}
        assert st.extra["joints"] == 2 and st.extra["boot"] == pub.boot
        assert st.last_error.startswith("reference refused: ")
        assert st.device == "drv4" and st.rate_hz >= 0


def test_status_once_per_period_and_nothing_after_close():
    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/drv5/status")
        pub = DevicePublisher(s, "drv5", joints=1, status_period=0.1, service="my-driver")
        statuses.wait_for(status_of("my-driver"))
        pub.publish(0.0, 1.0, 3.0)
        statuses.wait_for(status_of("my-driver", published=1))
        pub.close()
        pub.close()  # idempotent
        time.sleep(0.3)
        n = len(statuses.messages)
        time.sleep(0.4)
        assert len(statuses.messages) == n


class _Capture:
    """A stand-in for the Zenoh publisher inside DevicePublisher: keeps what is put."""

    def __init__(self) -> None:
        self.put_payloads: list[bytes] = []

    def put(self, payload: bytes) -> None:
        self.put_payloads.append(bytes(payload))

    def undeclare(self) -> None:
        pass


def test_encode_block_gives_the_payloads_publish_would_give():
    """The simulator's block path and the per-sample path write the same bytes."""
    rng = np.random.default_rng(2)
    n, J = 7, 3
    fields = {
        "position": rng.normal(size=(n, J)),
        "velocity": rng.normal(size=(n, J)),
        "torque": rng.normal(size=(n, J)),
        "normal_force": rng.uniform(0, 200, size=(n, J)),
        "damping_ref": rng.uniform(0, 10, size=(n, J)),
        "true_damping": rng.normal(size=(n, J)),
        "saturated": rng.random(size=(n, J)) < 0.5,
    }
    stamps = [1_000 + k for k in range(n)]
    with hub() as (_, ep), peer(ep) as s:
        with (
            DevicePublisher(s, "blk", joints=J, status_period=None, seq=40) as a,
            DevicePublisher(s, "blk2", joints=J, status_period=None, seq=40, boot=None) as b,
        ):
            b.boot = a.boot
            b._encoder.boot = a.boot
            a._pub, b._pub = _Capture(), _Capture()
            payloads = a.encode_block(stamps, fields)
            assert payloads is not None and a.seq == 40  # nothing published yet
            for p in payloads:
                a.put_encoded(p)
            for k in range(n):
                b.publish(**{f: v[k] for f, v in fields.items()}, stamp_ns=stamps[k])
            assert a._pub.put_payloads == b._pub.put_payloads
            assert a.seq == b.seq == 40 + n and a.counts["published"] == n
            assert wire.decode_sample(payloads[3]).seq == 43
            # anything unusual is left to publish(), which names the field
            bad = {**fields, "velocity": fields["velocity"].copy()}
            bad["velocity"][2, 1] = np.nan
            assert a.encode_block(stamps, bad) is None
            assert a.encode_block(stamps, {**fields, "torque": fields["torque"][:, :2]}) is None
            assert a.encode_block(stamps, {"position": fields["position"]}) is None
            # a boot id of the driver's own, with what a byte template must escape
            a.boot = b.boot = b._encoder.boot = 'run%d-ü"'
            a._pub, b._pub = _Capture(), _Capture()
            for p in a.encode_block(stamps[:2], {f: v[:2] for f, v in fields.items()}):
                a.put_encoded(p)
            for k in range(2):
                b.publish(**{f: v[k] for f, v in fields.items()}, stamp_ns=stamps[k])
            assert a._pub.put_payloads == b._pub.put_payloads
            assert wire.read_sample(a._pub.put_payloads[0]).boot == 'run%d-ü"'


def test_wait_for_subscriber_returns_once_one_subscribes_and_gives_up_after_the_timeout():
    with hub() as (h, ep), peer(ep) as s:
        with DevicePublisher(s, "wait1", joints=1, status_period=None) as pub:
            assert pub.wait_for_subscriber(0.3) is False  # nobody: it gives up
            stop = threading.Event()
            stop.set()
            assert pub.wait_for_subscriber(60.0, stop) is False  # a stop ends the wait
            samples = Watch(h, "vdamp/wait1/sample")
            assert pub.wait_for_subscriber(TIMEOUT) is True
            seq = pub.publish([0.0], [0.5], [1.5])
            deadline = time.monotonic() + TIMEOUT
            while not samples.messages and time.monotonic() < deadline:
                time.sleep(0.01)
            assert [m.seq for m in samples.messages] == [seq]  # its first sample arrives


def test_a_required_field_left_out_is_rejected_not_sent_without_it():
    # publish(None, v, tau) (a driver whose encoder read failed) went out through the fast path
    # as a sample without "position", which every receiver then rejects as invalid.
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/drv4/sample")
        with DevicePublisher(s, "drv4", joints=2, status_period=None) as pub:
            first = _until_received(pub, samples)
            assert pub.publish(None, [1.0, 1.0], [3.0, 3.0]) is None
            assert (
                pub.last_error == f"sample {first}: position: must be an array of numbers, got null"
            )
            assert pub.publish([0.0, 0.0], None, [3.0, 3.0]) is None
            assert pub.publish([0.0, 0.0], [1.0, 1.0], None) is None
            assert pub.counts["rejected"] == 3
            assert pub.publish([0.0, 0.0], [1.0, 1.0], [3.0, 3.0]) == first + 3
            samples.wait_for(lambda m: m.seq == first + 3, what="the next good sample")
        assert [m.seq for m in samples.messages] == [first + 3]  # only valid samples went out
