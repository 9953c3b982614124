"""The recorder under junk (vdamp_dash.recorder): real Zenoh on 127.0.0.1 with scouting off, a
real MCAP file. A flood of 70,000 distinct junk keys (keys that are no vdamp key, fake devices
by the thousand), an oversized payload and an estimator-state reply under a 250-character
device name: every real sample is recorded, and the recording starts."""

from __future__ import annotations

import json
import time

import pytest
import zenoh

from tests.conftest import wait_until
from vdamp_dash import mcap_io, wire
from vdamp_dash.limits import MAX_RECORDED_CHANNELS
from vdamp_dash.recorder import Recorder, recorded_key
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

T0 = 1_765_000_000_000_000_000
JUNK_KEYS = 70_000
REAL_SAMPLES = 1_500
BLOCK = zenoh.CongestionControl.BLOCK


def sample(seq: int) -> bytes:
    return wire.Sample(
        seq=seq, stamp_ns=T0 + seq * 1_000_000, position=[0.0], velocity=[0.5], torque=[1.0]
    ).to_json()


@pytest.fixture
def peers():
    ep = free_tcp_endpoint()
    with zenoh.open(test_config(listen=ep)) as a, zenoh.open(test_config(connect=ep)) as b:
        time.sleep(0.3)
        yield a, b


def test_the_recorded_keys_are_the_wires_and_its_two_extensions():
    for key in (
        "vdamp/rig1/sample",
        "vdamp/rig1/estimator/config",
        "vdamp/rig1/reestimate",
        "vdamp/rig1/sim/excitation",
    ):
        assert recorded_key(key), key
    for key in (
        "vdamp/rig1/junk",
        "vdamp/rig1/sample/x",
        "other/rig1/sample",
        "vdamp/" + "d" * 65 + "/sample",
        "vdamp/rig1",
        "vdamp/rig 1/sample",
    ):
        assert not recorded_key(key), key


def test_a_flood_of_junk_keys_leaves_every_real_sample_recorded(peers, tmp_path):
    pub_s, rec_s = peers
    long_name = "x" * 250
    # an estimator-state reply under a device name no file name can hold
    queryable = pub_s.declare_queryable(
        f"vdamp/{long_name}/estimator/state",
        lambda q: q.reply(f"vdamp/{long_name}/estimator/state", json.dumps({"params": {}})),
    )
    rec = Recorder(rec_s, tmp_path, state_timeout_s=1.0)
    path = rec.start()  # (before: "File name too long", and no recording)
    assert long_name not in path and rec.states == {}
    real = pub_s.declare_publisher(wire.sample_key("rig1"), congestion_control=BLOCK)
    sent: list[bytes] = []

    def real_sample() -> None:
        data = sample(len(sent))
        real.put(data)
        sent.append(data)

    for _ in range(REAL_SAMPLES // 3):  # the real device first ...
        real_sample()
    junk = b'{"v":1,"junk":true}'
    for i in range(JUNK_KEYS):  # ... then the flood, the real samples among it ...
        if i % 2:
            key = f"vdamp/fake{i}/sample"  # a vdamp key of a fake device
        else:
            key = f"vdamp/junk{i}/not-a-kind-{i}"  # no vdamp key
        pub_s.put(key, junk, congestion_control=BLOCK)
        if i % 100 == 0:
            real_sample()
    pub_s.put(
        wire.status_key("rig1"), b" " * (wire.MAX_PAYLOAD_BYTES + 1), congestion_control=BLOCK
    )
    while len(sent) < REAL_SAMPLES:  # ... and after it
        real_sample()
    key = wire.sample_key("rig1")
    wait_until(lambda: rec.stats.counts.get(key, 0) >= len(sent), 120, what="every real sample")
    time.sleep(0.3)
    stats = rec.stop()
    queryable.undeclare()
    assert stats.error is None and stats.dropped == 0
    assert stats.counts[key] == len(sent) == REAL_SAMPLES
    assert len(stats.counts) == MAX_RECORDED_CHANNELS  # rig1's sample and the first fakes
    # every junk message was ignored or recorded (fake devices up to the cap), none lost
    fakes = sum(n for t, n in stats.counts.items() if t != key)
    assert fakes == MAX_RECORDED_CHANNELS - 1
    assert stats.ignored == JUNK_KEYS - fakes + 1  # (+1: the oversized status)
    with mcap_io.open_recording(path) as r:
        assert r.intact
        assert [m.data for m in r.messages([key])] == sent
        assert len(r.channels) == MAX_RECORDED_CHANNELS


def test_an_oversized_payload_is_named_with_its_key_and_the_limit(peers, tmp_path):
    pub_s, rec_s = peers
    junk = "vdamp/rig1/what: not recorded: not a vdamp key"
    with Recorder(rec_s, tmp_path, state_timeout_s=0) as rec:

        def refused_junk() -> bool:
            # a put reaches the recorder once its subscription has reached the publishing
            # session (not at once on a loaded machine): put until the first one is refused
            if rec.stats.ignored:
                return True
            pub_s.put("vdamp/rig1/what", b"{}", congestion_control=BLOCK)
            return False

        wait_until(refused_junk, 30, what="the refusal of a key not the wire's")
        assert rec.stats.last_ignored == junk
        pub_s.put(
            wire.status_key("rig1"), b" " * (wire.MAX_PAYLOAD_BYTES + 1), congestion_control=BLOCK
        )
        # (junk put before it arrives first: one session's puts to one subscriber stay in order)
        wait_until(lambda: rec.stats.last_ignored != junk, 30, what="the oversized refusal")
        assert rec.stats.last_ignored == (
            f"vdamp/rig1/status: not recorded: a payload of {wire.MAX_PAYLOAD_BYTES + 1:,} "
            f"bytes, more than the limit of {wire.MAX_PAYLOAD_BYTES:,} (wire.MAX_PAYLOAD_BYTES)"
        )
    assert rec.stats.messages == 0


def test_a_device_name_made_up_in_a_files_metadata_is_left_out(tmp_path):
    path = tmp_path / "made-up.mcap"
    long_name = "x" * 250
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh)
        w.start(
            {
                f"estimator_state.{long_name}": json.dumps({"params": {}}),
                "estimator_state.rig1": json.dumps({"params": {}}),
            }
        )
        w.write(wire.sample_key("rig1"), sample(0), T0, T0)
        w.finish()
    with mcap_io.open_recording(path) as r:
        assert r.session["estimator_state"] == {"rig1": {"params": {}}}
