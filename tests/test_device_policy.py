"""The device policy (vdamp_dash.device_policy): its shortcuts against the plain rules, and the
live estimator and re-estimation taking the same rules from it."""

from __future__ import annotations

import json
from dataclasses import fields
from types import SimpleNamespace

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash import wire
from vdamp_dash.device_policy import (
    ACCEPTED,
    DeviceEstimator,
    admit,
    admit_run,
    apply_config,
    encode_estimate,
    encode_estimates,
    joint_count_changed,
    read_motion,
)
from vdamp_dash.recording.format import RecordedMessage
from vdamp_dash.recording.reestimate import Reestimator
from vdamp_dash.service import Seq, SeqTracker

_steps = st.lists(
    st.tuples(st.integers(0, 2000), st.sampled_from([None, "a", "b"])), min_size=1, max_size=60
)


@settings(max_examples=200, deadline=None)
@given(_steps)
def test_admit_gives_the_verdicts_and_state_of_seq_tracker_check(steps):
    fast, plain = SeqTracker(), SeqTracker()
    for seq, boot in steps:
        assert admit(fast, seq, boot) == plain.check(seq, boot)
        assert (fast.last, fast.boot) == (plain.last, plain.boot)


class _S:
    def __init__(self, seq: int, boot: object, joints: int) -> None:
        self.seq, self.boot = seq, boot
        self.velocity = self.torque = [0.0] * joints


@settings(max_examples=200, deadline=None)
@given(
    st.integers(0, 50),
    st.sampled_from([None, "a", "b"]),
    st.lists(st.tuples(st.integers(0, 3), st.sampled_from([None, "a", "b", 7])), max_size=20),
)
def test_admit_run_takes_a_run_only_when_each_sample_is_simply_the_next(last, boot, steps):
    tracker = SeqTracker()
    tracker.last, tracker.boot = last, boot
    seq, samples = last, []
    for step, b in steps:
        seq += step
        samples.append(_S(seq, b, 2))
    one_by_one = SeqTracker()
    one_by_one.last, one_by_one.boot = last, boot
    verdicts = [admit(one_by_one, s.seq, s.boot)[0] for s in samples]
    simple = bool(samples) and all(v is Seq.NEXT for v in verdicts)
    simple &= all(type(s.boot) is str or s.boot is None for s in samples)
    simple &= len({s.boot for s in samples}) <= 1
    assert admit_run(tracker, 2, samples) is simple
    if simple:
        assert (tracker.last, tracker.boot) == (one_by_one.last, one_by_one.boot)
    else:
        assert (tracker.last, tracker.boot) == (last, boot)


def test_another_joint_count_restarts_the_sequence():
    tracker = SeqTracker()
    tracker.check(5, "a")
    assert not joint_count_changed(tracker, None, 3) and tracker.last == 5
    assert not joint_count_changed(tracker, 3, 3) and tracker.last == 5
    assert joint_count_changed(tracker, 3, 2)
    assert (tracker.last, tracker.boot) == (None, None)
    assert admit(tracker, 0, None)[0] is Seq.FIRST and Seq.FIRST in ACCEPTED


def test_read_motion_reads_boot_as_the_wire_and_leaves_the_rest_to_it():
    s = wire.Sample(seq=3, stamp_ns=4, position=[0.0], velocity=[1.0], torque=[2.0])
    m = read_motion(s.to_json().replace(b'"v":1', b'"v":1,"boot":12'))
    assert (m.seq, m.stamp_ns, m.velocity, m.torque, m.boot) == (3, 4, [1.0], [2.0], "12")
    assert read_motion(s.to_json()).boot is None
    assert read_motion(b'{"v":1,"seq":1,"stamp_ns":2,"velocity":[1],"torque":[1,2]}') is None
    assert read_motion(b'{"v":1,"seq":-1,"stamp_ns":2,"velocity":[1],"torque":[1]}') is None


def test_a_refused_config_changes_nothing_and_an_accepted_one_resets_when_asked():
    params = EstimatorParams()
    est = DampingEstimator(params, 1)
    est.update([1.0], [2.0])
    w = est.weights.copy()
    # (the wire refuses such a config already; the parameters have the last word)
    bad = SimpleNamespace(params={"lambda_min": 2.0}, reset=True)
    try:
        apply_config(params, est, bad)
    except ValueError as exc:
        assert str(exc).startswith("lambda_min")
    else:
        raise AssertionError("a config out of bounds was applied")
    assert est.params == params and np.array_equal(est.weights, w)
    new = apply_config(params, est, wire.Config(params={"lambda_min": 0.9}, reset=True))
    assert new.lambda_min == 0.9 and est.params == new
    assert np.array_equal(est.weights, DampingEstimator(new, 1).weights)


def test_block_and_one_sample_encoders_clip_alike():
    rng = np.random.default_rng(3)
    est = DampingEstimator(EstimatorParams(), 2)
    out = est.run(rng.normal(size=(8, 2)), rng.normal(size=(8, 2)))
    out.damping[2, 1] = 1e30  # beyond wire.LIMIT_ESTIMATE: written as the bound
    out.weights[5, 0, 0] = -1e30
    block = encode_estimates(list(range(8)), list(range(8)), out, 4)
    for k in range(8):
        row = type(out)(*(getattr(out, f.name)[k] for f in fields(out)))
        assert block[k] == encode_estimate(k, k, row, 4)
    assert json.loads(block[2])["damping"][1] == wire.LIMIT_ESTIMATE
    assert json.loads(block[5])["weights"][0][0] == -wire.LIMIT_ESTIMATE


def _payload(seq: int, v: float, boot: str | None = None, joints: int = 1) -> bytes:
    d = {"v": 1, "seq": seq, "stamp_ns": seq * 1000, "position": [0.0] * joints}
    d.update(velocity=[v] * joints, torque=[2.0 * v + 0.1] * joints)
    if boot is not None:
        d["boot"] = boot
    return json.dumps(d).encode()


def test_live_and_re_estimation_treat_a_messy_stream_alike():
    """Duplicates, late samples, a gap, a rejected payload, a restart, another joint count and
    configs: the live core's estimates are those of the re-estimator fed the same messages."""
    rng = np.random.default_rng(8)
    stream: list[tuple[str, bytes]] = []
    seqs = [*range(0, 40), 39, 38, *range(45, 80), *range(0, 30)]
    boots = ["a"] * 77 + ["b"] * 30
    for k, (seq, boot) in enumerate(zip(seqs, boots, strict=True)):
        stream.append(("sample", _payload(seq, float(rng.normal()), boot, 1 if k < 90 else 2)))
        if k == 20:
            stream.append(("sample", b'{"v":1,"seq":"x"}'))
        if k in (30, 60):
            stream.append(("config", wire.Config(params={"lambda_min": 0.9 + k / 1000}).to_json()))
    live = DeviceEstimator("rig", EstimatorParams())
    expected = []
    for kind, data in stream:
        if kind == "sample":
            out = live.on_sample(data)
            if out is not None:
                expected.append(out)
        else:
            assert live.on_config(data)
    r = Reestimator(EstimatorParams(), follow_configs=True, estimate_devices=())
    msgs = [
        RecordedMessage(wire.key(kind, "rig"), i, i, data) for i, (kind, data) in enumerate(stream)
    ]
    got = [p for b in r.feed(msgs) + r.finish() for p in b.payloads()]
    assert got == expected
    assert live.counts["rejected"] == r.rejected == 1
    assert live.counts["duplicate"] + live.counts["out_of_order"] == r.ignored == 2
    assert live.counts["restarts"] == 1 and live.counts["joints_changed"] == 1
