"""The re-estimator takes a chunk's messages in batches per device and kind
(:meth:`Reestimator.feed`): on a stream full of what the service treats specially (gaps,
duplicates, late samples, restarts with and without boot ids, a joint count that changes,
invalid samples, configs of devices with and without recorded estimates, estimates before a
device's first sample), chunks of any size give what feeding one message at a time, each
sample through :meth:`Reestimator._on_sample`, gives."""

from __future__ import annotations

import json
import random

import numpy as np
import pytest

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash import mcap_io, wire
from vdamp_dash.estimator_service import encode_estimate
from vdamp_dash.mcap_estimate import Reestimator


def _sample(seq: int, joints: int, boot=None, bad: bool = False) -> bytes:
    d = {
        "v": 1,
        "seq": seq,
        "stamp_ns": 1_000_000 * seq,
        "position": [0.0] * joints,
        "velocity": [0.3 + 0.01 * ((seq * 7) % 13)] * joints,
        "torque": [-1.1 + 0.02 * ((seq * 5) % 11)] * joints,
    }
    if boot is not None:
        d["boot"] = boot
    if bad:
        d["velocity"] = [float("nan")] * joints if seq % 2 else "fast"
    return json.dumps(d).encode()


def _estimate(seq: int, rev: int) -> bytes:
    return (
        b'{"v":1,"seq":%d,"stamp_ns":%d,"damping":[1.0],"torque_est":[0.0],"forgetting":[1.0],'
        b'"weights":[[1.0,1.0]],"damping_std":[1.0],"updated":[false],"config_rev":%d,'
        b'"error":[0.0]}' % (seq, 1_000_000 * seq, rev)
    )


def _stream(seed: int) -> list[mcap_io.RecordedMessage]:
    """Two devices with recorded estimates (rig1 with boot ids, rig2 without) and one without
    (rig3), with every kind of anomaly at random places."""
    rnd = random.Random(seed)
    out: list[mcap_io.RecordedMessage] = []
    t = 0
    seqs = {"rig1": 5000, "rig2": 5000, "rig3": 5000}
    joints = {"rig1": 1, "rig2": 2, "rig3": 1}
    boots = {"rig1": "b0", "rig2": None, "rig3": None}
    rev = {"rig1": 0, "rig2": 0}

    def put(topic: str, data: bytes, seq: int = 0) -> None:
        nonlocal t
        t += 1
        out.append(mcap_io.RecordedMessage(topic, t, t, data, seq))

    put(wire.estimate_key("rig2"), _estimate(5000, 0))  # before rig2's first sample
    for _ in range(1500):
        dev = rnd.choice(("rig1", "rig1", "rig2", "rig3"))
        r = rnd.random()
        if r < 0.02:
            seqs[dev] += rnd.randint(2, 40)  # a gap
        elif r < 0.03:
            seqs[dev] -= rnd.randint(1, 3)  # duplicate or late
        elif r < 0.035:
            if boots[dev] is not None:
                boots[dev] = f"b{rnd.randint(1, 9)}"  # a restart with a new boot id
            else:
                seqs[dev] -= 1000  # a restart without one
        elif r < 0.04:
            joints[dev] = 3 - joints[dev]  # another joint count
        elif r < 0.05 and dev != "rig3":
            put(wire.config_key(dev), b'{"lambda_min": %.3f}' % rnd.uniform(0.8, 0.99))
            rev[dev] += 1
        elif r < 0.055:
            put(wire.config_key("rig3"), b'{"lambda_c": %.3f}' % rnd.uniform(0.8, 0.99))
        seq = seqs[dev]
        bad = rnd.random() < 0.02
        put(wire.sample_key(dev), _sample(seq, joints[dev], boots[dev], bad))
        if dev != "rig3" and not bad and rnd.random() > 0.02:  # some estimates not recorded
            put(wire.estimate_key(dev), _estimate(seq, rev[dev]))
        seqs[dev] += 1
    return out


def _run(messages, size: int, lean: bool, **kw) -> tuple[list, tuple, list]:
    r = Reestimator(EstimatorParams(), **kw)
    r.lean = lean
    got = []
    blocks = []
    for k in range(0, len(messages), size):
        blocks += r.feed(messages[k : k + size])
    blocks += r.finish()
    for b in blocks:
        for k, payload in enumerate(b.payloads()):
            got.append((b.device, b.index[k], b.at[k], b.seq[k], b.config_rev, payload))
    counts = (r.rejected, r.ignored, r.skipped, r.diverged, r.samples, r.fed)
    return sorted(got), counts, sorted(r.warnings)


def _feed_in_batches(m, size: int, lean: bool):
    """A reproducing Reestimator of device "rig" fed ``m`` (topic, payload) ``size`` messages
    at a time, and every block it returned, its finish() included."""
    msgs = [mcap_io.RecordedMessage(t, k, k, d, k) for k, (t, d) in enumerate(m)]
    r = Reestimator(EstimatorParams(), estimate_devices=["rig"])
    r.lean = lean
    blocks = []
    for k in range(0, len(msgs), size):
        blocks += r.feed(msgs[k : k + size])
    return r, blocks + r.finish()


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("lean", [True, False], ids=["lean", "full"])
@pytest.mark.parametrize(
    "kw",
    [
        {"estimate_devices": ["rig1", "rig2"]},  # a reproduction
        {"follow_configs": False},  # a what-if run
    ],
    ids=["reproduce", "what-if"],
)
def test_chunks_of_any_size_give_what_one_message_at_a_time_gives(seed, lean, kw, monkeypatch):
    messages = _stream(seed)
    with monkeypatch.context() as m:  # the reference: every sample through _on_sample
        m.setattr(Reestimator, "_continues", lambda self, st, decoded: False)
        one = _run(messages, 1, lean, **kw)
    assert one[1][0] > 0 and one[1][1] > 0 and len(one[0]) > 1000  # rejected, ignored, estimated
    for size in (1, 7, 500, len(messages)):
        assert _run(messages, size, lean, **kw) == one


def _plain_sample(seq: int, joints: int = 1) -> bytes:
    return json.dumps(
        {
            "v": 1,
            "seq": seq,
            "stamp_ns": seq * 1_000_000,
            "position": [0.0] * joints,
            "velocity": [0.3 + 0.01 * (seq % 7)] * joints,
            "torque": [-1.0 + 0.02 * (seq % 5)] * joints,
        }
    ).encode()


@pytest.mark.parametrize("size", [1, 2, 5])
def test_a_config_recorded_after_the_first_estimate_applies_after_it(size):
    """Without a state snapshot the first estimate's config_rev (3: configs from before the
    recording) sets the revision; a config recorded after that estimate is not one of them,
    whatever the chunk size (in one chunk it was counted, and applied to sample 0)."""
    topics = ("vdamp/rig/sample", "vdamp/rig/estimate", "vdamp/rig/estimator/config")
    m = [
        (topics[0], _plain_sample(0)),
        (topics[1], _estimate(0, 3)),
        (topics[2], b'{"lambda_min": 0.8}'),
        (topics[0], _plain_sample(1)),
        (topics[1], _estimate(1, 4)),
    ]
    r, blocks = _feed_in_batches(m, size, lean=True)
    got = [(s, b.config_rev, b.out.damping[k, 0]) for b in blocks for k, s in enumerate(b.seq)]
    assert [(s, rev) for s, rev, _ in got] == [(0, 3), (1, 4)]
    est = DampingEstimator(EstimatorParams(), 1)  # sample 0 with the parameters at the start
    first = est.update(np.array([0.3]), np.array([-1.0]))
    est.set_params(lambda_min=0.8)  # sample 1 after the config
    second = est.update(np.array([0.31]), np.array([-0.98]))
    assert got[0][2] == first.damping[0] and got[1][2] == second.damping[0]
    assert r.warnings == []


def test_a_checkpoint_keeps_the_joint_count_and_the_counts():
    """A seek restores a checkpoint: a joint count that changes after it is still a fresh
    estimator (it was taken for late samples), and the counts and warnings come back."""
    one = [(q, 1) for q in range(10)]
    two = [(q, 2) for q in range(10)]  # another joint count, seq from 0 again
    msgs = [
        mcap_io.RecordedMessage("vdamp/rig/sample", k, k, _plain_sample(q, j), k)
        for k, (q, j) in enumerate(one + two)
    ]

    def run(seek: bool):
        r = Reestimator(EstimatorParams(), follow_configs=False)
        out = r.feed(msgs[:10])
        if seek:
            cp = r.checkpoint()
            r = Reestimator(EstimatorParams(), follow_configs=False)
            r.restore(cp)
        out += r.feed(msgs[10:]) + r.finish()
        counts = (r.rejected, r.ignored, r.skipped, r.diverged, r.samples, r.fed)
        return sum(len(b) for b in out), counts, r.warnings

    straight = run(False)
    assert straight[0] == 20
    assert run(True) == straight


@pytest.mark.parametrize("size", [1, 2, 1000])
@pytest.mark.parametrize("lean", [True, False], ids=["lean", "full"])
def test_estimates_recorded_before_their_samples_reproduce_from_the_first_sample(size, lean):
    """With the estimator as the Zenoh router, the recorder gets each estimate before its
    sample (the router runs its own subscriber first). The first estimate, recorded before the
    device's first sample, is that sample's: sample 0 is re-estimated and the re-estimates are
    those of the live estimator (sample 0 was left out, and every re-estimate after it
    differed)."""
    live = DampingEstimator(EstimatorParams(), 1)
    topic = "vdamp/rig/sample"
    m = []
    for q in range(200):
        s = _plain_sample(q)
        e = live.update(np.array([0.3 + 0.01 * (q % 7)]), np.array([-1.0 + 0.02 * (q % 5)]))
        m += [("vdamp/rig/estimate", encode_estimate(q, q * 1_000_000, e, 0)), (topic, s)]
    r, blocks = _feed_in_batches(m, size, lean)
    got = [p for b in blocks for p in b.payloads()]
    assert got == [d for t, d in m if t.endswith("/estimate")]
    assert r.skipped == 0 and r.warnings == []
