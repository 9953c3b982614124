"""Replay and re-estimation: same bytes in the same order over real Zenoh, the recorded estimates
reproduced from the recorded state and configs, seeking, the recordings folder and uploads."""

from __future__ import annotations

import json
import os
import queue
import re
import tempfile
import threading
import time
import types
import unicodedata

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator import DampingEstimator, EstimatorParams
from tests.conftest import wait_until
from tests.test_record import publish_kinds, sample
from tests.test_record_fixtures import T0, estimator_state, session_messages, write_session
from vdamp_dash import cli, mcap_io, wire
from vdamp_dash.mcap_estimate import Reestimator, load_estimates, reestimate
from vdamp_dash.recorder import Recorder
from vdamp_dash.replay import (
    ReplayController,
    check_upload_size,
    list_recordings,
    reestimate_key,
    resolve_recording,
    safe_name,
    validate_upload,
)
from vdamp_dash.service import SeqTracker
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


class FakeSession:
    """Stands for a zenoh session in the controller's logic tests: captures what is put."""

    def __init__(self) -> None:
        self.put: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()

    def declare_publisher(self, topic, **kw):
        session = self

        class Pub:
            def put(self, data):
                with session.lock:
                    session.put.append((topic, bytes(data)))

            def undeclare(self):
                pass

        return Pub()


@pytest.fixture
def peers():
    ep = free_tcp_endpoint()
    with zenoh.open(test_config(listen=ep)) as a, zenoh.open(test_config(connect=ep)) as b:
        time.sleep(0.3)
        yield a, b, ep


def capture(session: zenoh.Session, key: str = "vdamp/**"):
    got: list[tuple[str, bytes]] = []
    sub = session.declare_subscriber(
        key, lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
    )
    return sub, got


@pytest.fixture(scope="module")
def configs_session(tmp_path_factory):
    """A recorded session with a state snapshot and two configs applied late by the estimator."""
    path = tmp_path_factory.mktemp("rp") / "configs.mcap"
    s = session_messages(
        duration=3.0,
        joints=2,
        seed=3,
        record_from=0.7,
        configs={
            1.2: wire.Config({"lambda_min": 0.9}),
            2.1: wire.Config({"rho": 500.0}, reset=True),
        },
        apply_delay=9,
    )
    write_session(path, s)
    return path, s


def damping(payloads) -> np.ndarray:
    return np.array([wire.decode_estimate(p).damping for p in payloads])


# --------------------------------------------------------------------------------------------
# Same bytes, same order, over real Zenoh
# --------------------------------------------------------------------------------------------


def test_replay_gives_back_the_recorded_bytes_in_order(peers, tmp_path):
    a, b, _ = peers
    with Recorder(b, tmp_path, state_timeout_s=0) as rec:
        time.sleep(0.3)
        sent = publish_kinds(a, "rig1", 400)
        assert wait_until(lambda: rec.stats.messages >= len(sent))
    sub, got = capture(b)
    time.sleep(0.3)
    with ReplayController(a, with_control=True) as ctl:  # (every kind)
        ctl.load(rec.path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(30)
        assert ctl.published == len(sent) and ctl.ended and ctl.error is None
        assert wait_until(lambda: len(got) >= len(sent))
    sub.undeclare()
    assert got == sent


def test_replay_keeps_the_recorded_timing(tmp_path):
    path = tmp_path / "timed.mcap"
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh, fsync=False)
        w.start({})
        for k in range(5):
            w.write(wire.sample_key("d"), sample(k).to_json(), 10**18 + k * 100_000_000)
        w.finish()
    s = FakeSession()
    stamps = []
    real_put = s.declare_publisher

    def declare(topic, **kw):
        pub = real_put(topic, **kw)
        inner = pub.put

        def put(data):
            stamps.append(time.monotonic())
            inner(data)

        pub.put = put
        return pub

    s.declare_publisher = declare
    with ReplayController(s) as ctl:
        ctl.load(path)
        ctl.speed = 2.0
        ctl.play()
        assert ctl.wait(10)
    since = np.array(stamps) - stamps[0]
    # 100 ms apart when recorded, at speed 2: never published early (no upper bound asserted)
    assert len(since) == 5 and np.all(since >= np.arange(5) * 0.05 - 0.001)
    assert ctl.position_s == pytest.approx(0.4)


# --------------------------------------------------------------------------------------------
# Re-estimation reproduces the recorded estimates
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("delay", [0, -15, 400])
def test_reestimation_places_configs_where_the_estimator_applied_them(tmp_path, delay):
    """Applied with the sample they were recorded before, before samples recorded before them
    (-15), or long after (400: the estimator lagging)."""
    configs = {0.9: wire.Config({"lambda_min": 0.9}), 1.3: wire.Config({"order": 3})}
    s = session_messages(duration=1.8, record_from=0.5, configs=configs, apply_delay=delay)
    write_session(tmp_path / "c.mcap", s)
    with mcap_io.open_recording(tmp_path / "c.mcap") as rec:
        out, r = reestimate(rec)
        recorded = load_estimates(rec, "rig1")
    assert r.warnings == []
    np.testing.assert_array_equal(out["rig1"].seq, recorded.seq)
    np.testing.assert_allclose(out["rig1"].damping, recorded.damping, rtol=0, atol=1e-12)
    assert list(np.unique(recorded.config_rev)) == [0, 1, 2]


def test_reestimation_from_the_snapshot_reproduces_late_configs_exactly(configs_session):
    path, s = configs_session
    with mcap_io.open_recording(path) as rec:
        out, r = reestimate(rec)
        recorded = load_estimates(rec, "rig1")
    got = out["rig1"]
    assert r.warnings == [] and r.rejected == 0
    np.testing.assert_array_equal(got.seq, recorded.seq)
    np.testing.assert_allclose(got.damping, recorded.damping, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.weights, recorded.weights, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(got.config_rev, recorded.config_rev)
    assert set(recorded.config_rev.tolist()) == {0, 1, 2}


def test_without_following_config_rev_the_estimates_differ(configs_session):
    """The control experiment: applying configs where they were recorded is not exact."""
    path, _ = configs_session
    with mcap_io.open_recording(path) as rec:
        r = Reestimator(states=rec.session["estimator_state"], estimate_devices=[])
        blocks = [b for c in rec.readable_chunks() for b in r.feed(rec.chunk_messages(c))]
        recorded = load_estimates(rec, "rig1")
    d = np.concatenate([b.out.damping for b in blocks])
    assert d.shape == recorded.damping.shape
    assert np.max(np.abs(d - recorded.damping)) > 1e-9


def test_controller_publishes_reestimates_that_match_the_recorded(configs_session):
    path, s = configs_session
    fake = FakeSession()
    with ReplayController(fake, reestimate=True, with_control=True) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(30) and ctl.error is None
    re = [d for t, d in fake.put if t == reestimate_key("rig1")]
    rec = [d for t, d in fake.put if t == wire.estimate_key("rig1")]
    assert len(re) == len(rec) == ctl.reestimated
    np.testing.assert_allclose(damping(re), damping(rec), rtol=0, atol=1e-12)
    for p in re[:50]:
        wire.decode_estimate(p)  # valid wire payloads
    # the recorded messages are published unchanged and in order, re-estimates interleaved
    assert [x for x in fake.put if x[0] != reestimate_key("rig1")] == [
        (t, d) for t, d, _ in s.messages
    ]


@pytest.mark.parametrize("how", ["reproduce", "what-if"])
def test_reestimates_stream_right_behind_their_samples(configs_session, how):
    """A live replay draws the re-estimate beside the recorded one as it plays, not at the end:
    each re-estimate is published within a few messages of its sample."""
    path, _ = configs_session
    fake = FakeSession()
    reest = True if how == "reproduce" else EstimatorParams(lambda_min=0.9)
    with ReplayController(fake, reestimate=reest) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(30) and ctl.error is None
    at_sample: dict[int, int] = {}
    lags = []
    for i, (topic, data) in enumerate(fake.put):
        if topic == wire.sample_key("rig1"):
            at_sample[json.loads(data)["seq"]] = i
        elif topic == reestimate_key("rig1"):
            lags.append(i - at_sample[json.loads(data)["seq"]])
    assert len(lags) > 2000
    assert 0 < min(lags) and max(lags) <= 3  # after its sample (and the recorded estimate)


def test_seeking_gives_the_same_reestimates_as_playing_through(configs_session, monkeypatch):
    import vdamp_dash.recording.player as player

    monkeypatch.setattr(player, "CHECKPOINT_EVERY", 2)
    path, _ = configs_session
    fake = FakeSession()
    with ReplayController(fake, reestimate=True, kinds=["reestimate"]) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(30)
        through = {json.loads(p)["seq"]: p for _, p in fake.put}
        for target in (1.6, 0.3, 2.0):
            fake.put.clear()
            ctl.seek(target)
            ctl.play()
            assert ctl.wait(30)
            after = [json.loads(p)["seq"] for _, p in fake.put]
            assert after and after == sorted(after)
            assert damping([p for _, p in fake.put]) == pytest.approx(
                damping([through[q] for q in after]), abs=1e-12
            )
            assert min(after) >= 700 + int(target * 1000) - 1


def test_what_if_parameters_start_fresh_and_ignore_configs(configs_session):
    path, _ = configs_session
    params = EstimatorParams(lambda_min=0.98)
    fake = FakeSession()
    with ReplayController(fake, reestimate=params, kinds=["reestimate"]) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(30)
    with mcap_io.open_recording(path) as rec:
        from vdamp_dash.mcap_estimate import load_samples

        smp = load_samples(rec, "rig1")
    est = DampingEstimator(params, 2)
    want = est.run(smp.velocity, smp.torque).damping
    got = damping([p for _, p in fake.put])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert {json.loads(p)["config_rev"] for _, p in fake.put} == {0}


class EstimatorService:
    """The estimator service's part in a session, as the test sees it: samples and configs from
    Zenoh through a queue to a worker, estimates published, and the state queryable."""

    def __init__(self, session: zenoh.Session, device: str) -> None:
        self.q: queue.Queue = queue.Queue()
        self.est = DampingEstimator(EstimatorParams(), 1)
        self.rev = 0
        self.last = -1
        self.done = 0
        self.tracker = SeqTracker()
        self.lock = threading.Lock()
        put = self.q.put
        self.subs = [
            session.declare_subscriber(
                wire.sample_key(device), lambda s: put(("s", s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                wire.config_key(device), lambda s: put(("c", s.payload.to_bytes()))
            ),
        ]
        self.pub = session.declare_publisher(
            wire.estimate_key(device), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self.state_key = f"vdamp/{device}/estimator/state"
        self.queryable = session.declare_queryable(self.state_key, self.answer)
        self.thread = threading.Thread(target=self.work, daemon=True)
        self.thread.start()

    def answer(self, query: zenoh.Query) -> None:
        with self.lock:
            state = estimator_state(self.est, self.last, self.rev)
        query.reply(self.state_key, json.dumps(state).encode())

    def work(self) -> None:
        while True:
            item = self.q.get()
            if item is None:
                return
            kind, data = item
            with self.lock:
                if kind == "c":
                    c = wire.decode_config(data)
                    self.est.set_params(**c.params)
                    if c.reset:
                        self.est.reset()
                    self.rev += 1
                else:
                    s = wire.decode_sample(data)
                    verdict, _ = self.tracker.check(s.seq)
                    if verdict.value in ("duplicate", "out_of_order"):
                        continue
                    o = self.est.update(s.velocity, s.torque)
                    e = wire.Estimate(
                        seq=s.seq,
                        stamp_ns=s.stamp_ns,
                        damping=o.damping,
                        torque_est=o.torque_est,
                        forgetting=o.forgetting,
                        weights=o.weights,
                        damping_std=o.damping_std,
                        updated=o.updated,
                        config_rev=self.rev,
                        error=o.error,
                    )
                    self.pub.put(e.to_json())
                    self.last = s.seq
                self.done += 1

    def close(self) -> None:
        self.q.put(None)
        self.thread.join(5)
        for s in self.subs:
            s.undeclare()
        self.queryable.undeclare()
        self.pub.undeclare()


@pytest.mark.parametrize("service", ["emulated", "vdamp estimator"])
def test_a_live_session_over_zenoh_is_reproduced_from_its_recording(peers, tmp_path, service):
    """Samples and configs on Zenoh, an estimator service, a recorder started mid-session with
    the state snapshot; re-estimating the file gives the recorded estimates (those of
    ``vdamp estimator`` are written with 12 significant digits)."""
    a, b, _ = peers
    from sim import simulate

    r = simulate(2.0, joints=1, seed=11, reference={"profile": "eq31"})
    if service == "emulated":
        svc = EstimatorService(a, "rig1")
        rtol, atol = 0.0, 1e-12
    else:
        from vdamp_dash.estimator_service import EstimatorService as Real

        real = Real(a).start()
        svc = type("S", (), {"close": real.stop})()
        rtol, atol = 1e-11, 1e-12
    pub = a.declare_publisher(
        wire.sample_key("rig1"), congestion_control=zenoh.CongestionControl.BLOCK
    )
    cfg = a.declare_publisher(wire.config_key("rig1"))

    def publish(k: int) -> None:
        pub.put(
            wire.Sample(
                seq=k,
                stamp_ns=10**18 + k * 10**6,
                position=r.position[k],
                velocity=r.velocity[k],
                torque=r.torque[k],
            ).to_json()
        )

    try:
        est_seen: list[int] = []
        probe = b.declare_subscriber(
            wire.estimate_key("rig1"),
            lambda m: est_seen.append(json.loads(m.payload.to_bytes())["seq"]),
        )
        time.sleep(0.3)
        for k in range(301):  # before the recording
            publish(k)
        assert wait_until(lambda: est_seen and est_seen[-1] >= 300, timeout=30)
        probe.undeclare()
        with Recorder(b, tmp_path, state_timeout_s=2.0) as rec:
            time.sleep(0.3)
            assert rec.states["rig1"]["seq"] == 300
            for k in range(301, 2000):
                publish(k)
                if k == 900:
                    cfg.put(wire.Config({"lambda_min": 0.9}).to_json())
                if k == 1500:
                    cfg.put(wire.Config({"rho": 300.0, "p0": 50.0}, reset=True).to_json())
                if k % 50 == 0:
                    time.sleep(0.005)
            # (30 s: on a loaded machine the service and recorder take seconds to catch up)
            assert wait_until(
                lambda: rec.stats.counts.get(wire.estimate_key("rig1"), 0) >= 1699, timeout=30
            )
    finally:
        svc.close()
    with mcap_io.open_recording(rec.path) as f:
        out, re = reestimate(f)
        recorded = load_estimates(f, "rig1")
    assert re.warnings == []
    got = out["rig1"]
    common, i, k = np.intersect1d(got.seq, recorded.seq, return_indices=True)
    assert common.size == 1699
    np.testing.assert_allclose(got.damping[i], recorded.damping[k], rtol=rtol, atol=atol)
    np.testing.assert_allclose(got.weights[i], recorded.weights[k], rtol=rtol, atol=atol)
    np.testing.assert_array_equal(got.config_rev[i], recorded.config_rev[k])
    assert recorded.config_rev[-1] == 2


# --------------------------------------------------------------------------------------------
# Controller behaviour
# --------------------------------------------------------------------------------------------


def test_pause_play_seek_loop_and_range(configs_session):
    path, s = configs_session
    fake = FakeSession()
    ctl = ReplayController(fake, kinds=["sample"])
    with pytest.raises(ValueError, match="no recording"):
        ctl.play()
    rec = ctl.load(path)
    assert ctl.duration_s == pytest.approx(rec.duration_s) and ctl.position_s == 0
    ctl.speed = 4.0
    ctl.play()
    assert wait_until(lambda: ctl.position_s > 0.2)
    ctl.pause()
    time.sleep(0.1)
    at = ctl.position_s
    n = len(fake.put)
    time.sleep(0.2)
    assert ctl.position_s == at and len(fake.put) == n and not ctl.playing
    ctl.speed = 0
    ctl.play()
    assert ctl.wait(10)
    seqs = [json.loads(p)["seq"] for _, p in fake.put]
    assert seqs == list(range(700, 3000))  # every sample once, across the pause
    fake.put.clear()
    ctl.set_range(1.0, 1.5)
    ctl.play()
    assert ctl.wait(10)
    seqs = [json.loads(p)["seq"] for _, p in fake.put]
    assert seqs[0] >= 1699 and seqs[-1] <= 2201 and len(seqs) == pytest.approx(500, abs=3)
    fake.put.clear()
    ctl.loop = True
    ctl.play()
    assert wait_until(lambda: len(fake.put) > 1200)
    ctl.pause()
    seqs = [json.loads(p)["seq"] for _, p in fake.put]
    assert seqs.count(seqs[0]) >= 2  # looped
    with pytest.raises(ValueError):
        ctl.speed = -1
    ctl.close()
    ctl.close()


def test_a_seek_while_a_message_is_being_published_is_not_lost(configs_session):
    """A seek that lands while the replay thread is inside ``put`` (after it checked for a seek,
    before it noted the message's position) moves the replay all the same."""
    path, _ = configs_session
    fake = FakeSession()
    ctl = ReplayController(fake, kinds=["sample"])
    ctl.load(path)
    ctl.speed = 0
    put = fake.declare_publisher

    def declare_publisher(topic, **kw):
        pub = put(topic, **kw)
        inner = pub.put

        def hooked(data):
            inner(data)
            if len(fake.put) == 200:
                ctl.seek(2.0)

        pub.put = hooked
        return pub

    fake.declare_publisher = declare_publisher
    ctl.play()
    assert ctl.wait(10)
    seqs = [json.loads(p)["seq"] for _, p in fake.put]
    assert seqs[:200] == list(range(700, 900))
    assert seqs[200] == pytest.approx(2700, abs=2)  # 2 s after the first recorded sample
    ctl.close()


def test_topics_that_cannot_be_published_are_named_and_left_out(tmp_path, capsys):
    """A foreign file: a ROS-style topic (no Zenoh key expression) and protobuf messages on a
    vdamp key are not replayed, each named with the reason; the rest is."""
    from mcap.writer import Writer

    path = tmp_path / "foreign.mcap"
    good = []
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("vdamp.v1.sample", "jsonschema", wire.schema_bytes("sample"))
        ok = w.register_channel(wire.sample_key("d"), "json", sid)
        ros = w.register_channel("/joint_states", "json", 0)
        proto = w.register_channel(wire.sample_key("p"), "protobuf", 0)
        for k in range(50):
            t = 1_765_000_000_000_000_000 + k * 1_000_000
            data = sample(k).to_json()
            good.append(data)
            w.add_message(ok, t, data, t)
            w.add_message(ros, t, b'{"position": [0.1]}', t)
            w.add_message(proto, t, b"\x08\x01", t)
        w.finish()
    fake = FakeSession()
    with ReplayController(fake) as ctl:
        ctl.load(path)
        assert set(ctl.unplayable) == {"/joint_states", wire.sample_key("p")}
        assert "not under vdamp/**" in ctl.unplayable["/joint_states"]
        assert "protobuf, not JSON" in ctl.unplayable[wire.sample_key("p")]
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(10) and ctl.error is None
    assert [p for _, p in fake.put] == good
    with zenoh.open(test_config()) as session, ReplayController(session) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(10) and ctl.error is None and ctl.published == 50


def test_load_rejects_a_bad_file(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_text("hello")
    with ReplayController(FakeSession()) as ctl, pytest.raises(ValueError, match="not an MCAP"):
        ctl.load(p)


def test_remap_publishes_a_device_under_another_name(configs_session):
    """--remap rig1=rig1-replay: every key moves to the new device, payloads unchanged except the
    statuses' device (which the wire requires to match the key)."""
    path, s = configs_session
    fake = FakeSession()
    remap = {"rig1": "rig1-replay"}
    with ReplayController(fake, reestimate=True, remap=remap, with_control=True) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(30) and ctl.error is None
    assert fake.put and all(t.startswith("vdamp/rig1-replay/") for t, _ in fake.put)
    recorded = [(t.replace("vdamp/rig1/", "vdamp/rig1-replay/"), d) for t, d, _ in s.messages]
    replayed = [(t, d) for t, d in fake.put if t != reestimate_key("rig1-replay")]
    assert len(replayed) == len(recorded)
    statuses = 0
    for (t, d), (t0, d0) in zip(replayed, recorded, strict=True):
        assert t == t0
        if t.endswith("/status"):
            statuses += 1
            st = wire.decode_message(t, d)[2]  # the key's device and the payload's agree
            assert st.device == "rig1-replay"
            assert {**json.loads(d0), "device": "rig1-replay"} == json.loads(d)
        else:
            assert d == d0
    assert statuses > 0 and ctl.reestimated > 2000


def test_remap_publishes_a_status_nested_too_deep_as_recorded(tmp_path):
    """A recorded status deeper than the JSON parser goes is not a status whose device could be
    renamed: --remap publishes it as recorded, and the replay goes on (it stopped with 'replay
    stopped: maximum recursion depth exceeded')."""
    deep = b'{"device":"rig1","k":' + b"[" * 100_000 + b"]" * 100_000 + b"}"
    msgs = [
        (wire.status_key("rig1"), deep, T0),
        (wire.sample_key("rig1"), sample(0).to_json(), T0 + 1_000_000),
    ]
    path = tmp_path / "deep.mcap"
    write_session(path, types.SimpleNamespace(messages=msgs, snapshot=None))
    fake = FakeSession()
    with ReplayController(fake, remap={"rig1": "new"}) as ctl:
        ctl.load(path)
        ctl.speed = 0
        ctl.play()
        assert ctl.wait(10) and ctl.error is None
    assert fake.put == [(wire.status_key("new"), deep), (wire.sample_key("new"), msgs[1][1])]


def test_replay_command_with_start_and_end(peers, configs_session, capsys):
    a, b, ep = peers
    path, _ = configs_session
    sub, got = capture(a, wire.sample_key("rig1"))
    time.sleep(0.3)
    argv = [
        "replay",
        str(path),
        "--speed",
        "0",
        "--start",
        "0.5",
        "--end",
        "1.0",
        "--reestimate",
        "--connect",
        ep,
        "--listen",
        "tcp/127.0.0.1:0",
        "--no-multicast",
        "--no-progress",
    ]
    assert cli.main(argv) == 0
    assert wait_until(lambda: len(got) >= 499)
    time.sleep(0.2)
    sub.undeclare()
    seqs = [json.loads(d)["seq"] for _, d in got]
    assert abs(len(seqs) - 500) <= 2 and 1199 <= seqs[0] <= 1201
    assert "re-estimates" in capsys.readouterr().err


def test_a_fast_replay_delivers_every_message_before_it_exits(peers, configs_session, capsys):
    a, b, ep = peers
    path, _ = configs_session
    sub, got = capture(a, "vdamp/**")
    time.sleep(0.3)
    argv = ["replay", str(path), "--speed", "0", "--connect", ep, "--listen", "tcp/127.0.0.1:0",
            "--no-multicast", "--no-progress"]  # fmt: skip
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    replayed = int(re.search(r"replayed ([\d,]+) messages", err).group(1).replace(",", ""))
    time.sleep(0.5)  # (what arrived arrived before the session closed)
    sub.undeclare()
    assert len(got) == replayed, (len(got), replayed)


@pytest.mark.parametrize(
    "argv, word",
    [
        (["--speed", "-1"], "--speed"),
        (["--start", "2", "--end", "1"], "--end"),
        (["--start", "99"], "lasts"),
        (["--remap", "rig1"], "--remap 'rig1': expected D=NEW"),
        (["--remap", "rig1=a/b"], "--remap 'rig1=a/b'"),
        (["--remap", "rig1=a", "--remap", "rig1=b"], "already remapped"),
    ],
)
def test_replay_command_errors(configs_session, argv, word, capsys):
    path, _ = configs_session
    assert cli.main(["replay", str(path), *argv, "--no-multicast"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error:") and word in err and "Traceback" not in err


# --------------------------------------------------------------------------------------------
# The recordings folder, uploads
# --------------------------------------------------------------------------------------------


def test_list_recordings_lists_only_that_folder(configs_session, tmp_path):
    path, s = configs_session
    data = path.read_bytes()
    (tmp_path / "b_good.mcap").write_bytes(data)
    (tmp_path / "a_crashed.mcap").write_bytes(data[: len(data) // 2])
    (tmp_path / "notes.mcap").write_text("not a recording")
    (tmp_path / "other.txt").write_bytes(data)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "deep.mcap").write_bytes(data)
    os.symlink(path, tmp_path / "link.mcap")
    infos = {i.name: i for i in list_recordings(tmp_path)}
    assert set(infos) == {"b_good.mcap", "a_crashed.mcap", "notes.mcap"}
    good = infos["b_good.mcap"]
    assert good.intact and good.devices == ["rig1"] and good.size == len(data)
    assert good.messages == len(s.messages)
    assert good.counts["sample"] == good.counts["estimate"] == 2300
    assert good.counts["config"] == 2 and good.duration_s == pytest.approx(2.3, abs=0.01)
    assert good.start is not None and good.start.tzinfo is not None
    assert not infos["a_crashed.mcap"].intact and "not closed" in infos["a_crashed.mcap"].problem
    assert "not an MCAP file" in infos["notes.mcap"].problem
    assert list_recordings(tmp_path / "missing") == []


@pytest.mark.parametrize(
    "name",
    ["../x.mcap", "/etc/passwd", "sub/deep.mcap", "..", "", "link.mcap", "a.txt", "x\0.mcap"],
)
def test_resolve_recording_refuses_anything_outside_the_folder(configs_session, tmp_path, name):
    path, _ = configs_session
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "deep.mcap").write_bytes(b"x")
    (tmp_path / "a.txt").write_bytes(b"x")
    os.symlink(path, tmp_path / "link.mcap")
    with pytest.raises(ValueError):
        resolve_recording(name, tmp_path)


def test_resolve_recording_finds_a_recording(configs_session, tmp_path):
    path, _ = configs_session
    (tmp_path / "r.mcap").write_bytes(path.read_bytes())
    assert resolve_recording("r.mcap", tmp_path) == str(tmp_path / "r.mcap")


def test_validate_upload_saves_a_safe_copy(configs_session, tmp_path):
    path, _ = configs_session
    data = path.read_bytes()
    p1, problem = validate_upload("../../evil name!.mcap", data, folder=tmp_path)
    assert p1 == str(tmp_path / "evil_name.mcap") and problem is None
    p2, _ = validate_upload("evil name!.mcap", data, folder=tmp_path)
    assert p2 == str(tmp_path / "evil_name-2.mcap")
    assert open(p2, "rb").read() == data
    p3, _ = validate_upload("cut.mcap", data[: len(data) // 2], folder=tmp_path)  # readable part
    assert os.path.getsize(p3) == len(data) // 2
    assert sorted(os.listdir(tmp_path)) == ["cut.mcap", "evil_name-2.mcap", "evil_name.mcap"]
    assert safe_name("..") == "upload.mcap" and safe_name("a\\b\\c.MCAP") == "c.mcap"


def test_an_upload_refusal_names_the_file_as_it_was_sent(tmp_path):
    """A refusal names the file the user sent (``data.csv``), not the ``data.csv.mcap`` it
    would have been saved as; characters that would garble the message show as ``?``."""
    with pytest.raises(ValueError) as err:
        validate_upload("C:\\logs\\data.csv", b"t,velocity,torque\n0,1,2\n", folder=tmp_path)
    assert str(err.value).startswith("data.csv: not an MCAP file"), err.value
    with pytest.raises(ValueError) as err:
        validate_upload("run\u202egpj.mcap", b"", folder=tmp_path)
    assert str(err.value) == "run?gpj.mcap: the file is empty"
    with pytest.raises(ValueError) as err:
        check_upload_size("x" * 300 + ".mcap", 1 << 40)
    assert str(err.value).startswith("x" * 99 + "…: 1024 GiB"), err.value
    assert os.listdir(tmp_path) == []


def test_a_truncated_upload_says_what_was_lost(configs_session, tmp_path):
    """An upload cut short is saved (its readable part), and what open_recording reports as lost
    comes back with it."""
    path, s = configs_session
    data = path.read_bytes()
    cut = data[: len(data) * 6 // 10]  # the first 60 %: no summary, the last chunk cut in two
    saved, problem = validate_upload("cut.mcap", cut, folder=tmp_path)
    assert open(saved, "rb").read() == cut
    with mcap_io.open_recording(saved) as rec:
        assert not rec.intact and 0 < rec.message_count < len(s.messages)
        assert problem == rec.problem
    assert "not closed properly" in problem and "lost" in problem
    assert f"read {rec.message_count:,} messages" in problem
    _, problem = validate_upload("whole.mcap", data, folder=tmp_path)
    assert problem is None


@pytest.mark.parametrize(
    "name, saved",
    [
        ("Messung_Dämpfer_1.mcap", "Messung_Dämpfer_1.mcap"),
        ("Da\u0308mpfer.mcap", "Dämpfer.mcap"),  # decomposed (macOS): composed
        ("测量 数据.MCAP", "测量_数据.mcap"),
        ("हिन्दी.mcap", "हिन्दी.mcap"),  # vowel signs and virama (marks) after letters kept
        ("Ελληνικά-2.mcap", "Ελληνικά-2.mcap"),
        ("..\\..\\Über/Straße.mcap", "Straße.mcap"),
        ("._-Ärger", "Ärger.mcap"),
        ("\u0308x.mcap", "x.mcap"),  # a mark after nothing
        ("run\u202egpj.exe.mcap", "run_gpj.exe.mcap"),  # right-to-left override
        ("a\u200bb\u00a0c\u2028d.mcap", "a_b_c_d.mcap"),  # zero width space, nbsp, line sep.
        ("a\0b\x1fc\"d'e<f>g|h?i*j:k.mcap", "a_b_c_d_e_f_g_h_i_j_k.mcap"),
        ("\u202e\u200f.mcap", "upload.mcap"),
        ("report\u3164.mcap", "report.mcap"),  # a Hangul filler: a letter that shows as nothing
        ("\u3164\u115f.mcap", "upload.mcap"),
        ("Dämpfer\ufe0f.mcap", "Dämpfer.mcap"),  # a variation selector: an invisible mark
        ("a\u034fb\u17b4c.mcap", "a_b_c.mcap"),
        ("ü" * 300, "ü" * 100 + ".mcap"),  # 100 characters
        ("𝔘" * 300, "𝔘" * 50 + ".mcap"),  # 200 bytes of UTF-8 (4 each)
    ],
    ids=lambda x: ascii(x)[1:-1][:24],
)
def test_safe_name_keeps_unicode_letters(name, saved):
    assert safe_name(name) == saved


def test_an_upload_with_a_unicode_name_is_a_recording_of_the_folder(configs_session, tmp_path):
    path, _ = configs_session
    saved, _ = validate_upload("Messung_Dämpfer_1.mcap", path.read_bytes(), folder=tmp_path)
    assert saved == str(tmp_path / "Messung_Dämpfer_1.mcap")
    assert [i.name for i in list_recordings(tmp_path)] == ["Messung_Dämpfer_1.mcap"]
    assert resolve_recording("Messung_Dämpfer_1.mcap", tmp_path) == saved


@settings(max_examples=300, deadline=None)
@given(st.text(st.characters(exclude_categories=()), max_size=400))
def test_safe_name_is_a_plain_file_name_of_the_folder(name):
    out = safe_name(name)
    stem = out[:-5]
    assert out.endswith(".mcap") and stem and unicodedata.is_normalized("NFC", out)
    assert len(stem) <= 100 and len(out.encode()) <= 205
    assert not stem.startswith((".", "_", "-"))
    for k, ch in enumerate(stem):
        mark = unicodedata.category(ch).startswith("M") and k > 0
        assert ch.isalnum() or ch in "._-" or mark, (ch, unicodedata.name(ch, "?"))
    with tempfile.TemporaryDirectory() as folder:
        with open(os.path.join(folder, out), "wb") as fh:
            fh.write(b"x")
        assert os.listdir(folder) == [out]
        assert resolve_recording(out, folder) == os.path.join(folder, out)
        assert [i.name for i in list_recordings(folder)] == [out]


@pytest.mark.parametrize(
    "data, word",
    [
        (b"", "empty"),
        (b"hello, world", "not an MCAP file"),
        (mcap_io.MAGIC + b"\x01\x02", "nothing could be recovered"),
        (b"x" * 2000, "more than the limit"),
    ],
)
def test_validate_upload_refuses_bad_files(tmp_path, data, word):
    with pytest.raises(ValueError, match=word):
        validate_upload("up.mcap", data, max_bytes=1000, folder=tmp_path)
    assert os.listdir(tmp_path) == []
