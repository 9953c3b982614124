"""``vdamp estimator`` and ``vdamp sim`` as separate processes: start, bad input, restarts, stop.

The test process owns the hub (a router on a free loopback port, multicast off); the services
are ``vdamp`` subprocesses connected to it. Nothing here depends on wall-clock speed except the
stop after SIGTERM/SIGINT, with a generous bound.
"""

from __future__ import annotations

import signal

import numpy as np
import pytest
import zenoh

from tests.test_services_util import STOP_BOUND, Vdamp, Watch, hub, status_of, wait_subscribed
from vdamp_dash import wire

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def net():
    """The hub and one ``vdamp estimator`` subprocess estimating every device."""
    with hub() as (h, ep):
        est = Vdamp(ep, "estimator", "--log-level", "warning")
        try:
            wait_subscribed(h, "vdamp/probe/sample")
            yield h, ep, est
            assert est.running(), est.stderr()
        finally:
            took = est.terminate()
        assert took < STOP_BOUND, f"the estimator took {took:.2f} s to stop"
        assert "Traceback" not in est.stderr(), est.stderr()


def _sample(seq, v=1.0, J=1, boot="t1", **fields):
    s = wire.Sample(
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        position=np.zeros(J),
        velocity=np.full(J, v),
        torque=np.full(J, 3.0 * v),
        extra={"boot": boot},
        **fields,
    )
    return s.to_json()


_GOOD = b'{"v":1,"seq":%d,"stamp_ns":1,"position":[0],"velocity":[%s],"torque":[1]}'
MALFORMED = [
    b"",
    b"not json",
    b"\xff\xfe\x00",
    b"[1, 2, 3]",
    b'{"seq": 5}',
    _GOOD % (5, b"NaN"),
    _GOOD % (5, b"Infinity"),
    _GOOD % (5, b"1e999"),
    _GOOD % (5, b"1e300"),
    _GOOD % (5, b'"fast"'),
    _GOOD % (5, b"true"),
    _GOOD % (5, b"[1]"),
    b'{"v":1,"seq":5,"stamp_ns":1,"position":[0,0],"velocity":[1],"torque":[1]}',
    b'{"v":2,"seq":5,"stamp_ns":1,"position":[0],"velocity":[1],"torque":[1]}',
    b'{"v":1,"seq":-5,"stamp_ns":1,"position":[0],"velocity":[1],"torque":[1]}',
    b"[" * 200_000 + b"]" * 200_000,
    b'{"v":1,"pad":"' + b"x" * 1_200_000 + b'"}',
    b'{"v":1,"seq":5,"stamp_ns":1,"position":[0],"velocity":[1],"torque":[1],"x":'
    + b'{"a":' * 20
    + b"1"
    + b"}" * 20
    + b"}",
]


def test_malformed_payloads_are_counted_and_the_next_good_sample_is_estimated(net):
    h, _, est = net
    estimates = Watch(h, "vdamp/bad1/estimate")
    statuses = Watch(h, "vdamp/bad1/status")
    key = wire.sample_key("bad1")
    # BLOCK, as the publishers put: with Zenoh's default (DROP) a 1.2 MB payload can fill the
    # queue and the messages after it be dropped before they reach the estimator (seen in CI)
    pub = h.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    for seq in (0, 1, 2):
        pub.put(_sample(seq))
    for payload in MALFORMED:
        pub.put(payload)
    pub.put(_sample(2))  # duplicate
    pub.put(_sample(1))  # late
    pub.put(_sample(10))  # 3..9 missing
    e = estimates.wait_for(lambda m: m.seq == 10, what="the estimate of the next good sample")
    assert np.all(np.isfinite(e.damping)) and e.updated.all()
    st = statuses.wait_for(status_of("estimator", published=4), what="a status with the counts")
    assert st.counts["rejected"] == len(MALFORMED)
    assert (st.counts["duplicate"], st.counts["out_of_order"], st.counts["missing"]) == (1, 1, 7)
    assert st.counts["received"] == 4 + len(MALFORMED) + 2
    assert st.last_error and st.extra["seq"] == 10
    assert [m.seq for m in estimates.messages] == [0, 1, 2, 10]
    assert est.running()
    # the log is rate limited: one line per kind of problem, not one per sample
    assert est.stderr().count("rejected sample") <= 2, est.stderr()


def test_invalid_config_refused_with_reason_and_valid_one_applied_live(net):
    h, _, est = net
    estimates = Watch(h, "vdamp/cfg1/estimate")
    statuses = Watch(h, "vdamp/cfg1/status")
    h.put(wire.sample_key("cfg1"), _sample(0))
    estimates.wait_for(lambda m: m.seq == 0)
    h.put(wire.config_key("cfg1"), b'{"lambda_min": 0, "delta": 0.5}')
    st = statuses.wait_for(status_of("estimator", configs_refused=1))
    assert st.last_error.startswith("config refused: lambda_min: must be in (0, 1]")
    assert st.params["lambda_min"] == 0.95 and st.params["delta"] == 1e-4
    h.put(wire.config_key("cfg1"), b'{"order": 3, "lambda_min": 0.9}')
    h.put(wire.sample_key("cfg1"), _sample(1))
    e = estimates.wait_for(lambda m: m.seq == 1)
    assert e.config_rev == 1 and e.order == 3
    st = statuses.wait_for(status_of("estimator", configs=1))
    assert st.params["order"] == 3 and st.extra["config_rev"] == 1
    assert est.running()


def test_sim_restart_resyncs_and_references_from_the_wire(net):
    h, ep, est = net
    samples = Watch(h, "vdamp/p1/sample")
    estimates = Watch(h, "vdamp/p1/estimate")
    statuses = Watch(h, "vdamp/p1/status")
    sim_args = ("sim", "--device", "p1", "--joints", "2", "--rate", "500", "--log-level", "warning")
    with Vdamp(ep, *sim_args) as sim:
        first = estimates.wait_for(lambda m: m.seq >= 200, what="estimates from the sim")
        h.put(wire.reference_key("p1"), wire.Reference("constant", {"value": 6.5}).to_json())
        changed = samples.wait_for(lambda m: m.damping_ref[0] == 6.5, what="damping_ref 6.5")
        samples.wait_for(lambda m: m.seq > changed.seq + 100)
        after = [m for m in samples.messages if m.seq >= changed.seq]
        assert all(np.all(m.damping_ref == 6.5) for m in after)
        boot1 = changed.extra["boot"]
        took = sim.terminate()
        assert took < STOP_BOUND, f"the simulator took {took:.2f} s to stop"
        assert "Traceback" not in sim.stderr(), sim.stderr()
    last_before = max(m.seq for m in estimates.messages)
    assert last_before > first.seq
    estimates.clear()
    with Vdamp(ep, *sim_args) as sim2:
        # a new run: seq from 0 again, another boot id; the estimator resyncs
        e = estimates.wait_for(lambda m: 100 < m.seq < last_before, what="estimates after restart")
        st = statuses.wait_for(status_of("estimator", restarts=1), what="the restart counted")
        assert st.extra["boot"] != boot1
        ooo = st.counts["out_of_order"]
        st2 = statuses.wait_for(
            lambda m: status_of("estimator")(m) and m.extra["seq"] > e.seq + 500
        )
        assert st2.counts["out_of_order"] == ooo  # not counted as late for ever
        # stops on SIGINT (Ctrl-C) too
        took = sim2.terminate(signal.SIGINT)
        assert took < STOP_BOUND, f"the simulator took {took:.2f} s to stop on SIGINT"
        assert "Traceback" not in sim2.stderr(), sim2.stderr()
    assert est.running()


def test_estimator_restart_picks_up_the_next_samples():
    with hub() as (h, ep):
        estimates = Watch(h, "vdamp/r1/estimate")
        key = wire.sample_key("r1")
        seq = 0
        for round_ in range(2):
            with Vdamp(ep, "estimator", "--device", "r1", "--log-level", "warning") as est:
                wait_subscribed(h, key)
                start = seq
                for _ in range(20):
                    h.put(key, _sample(seq, v=0.5 + 0.01 * seq))
                    seq += 1
                got = estimates.wait_for(lambda m, s=seq: m.seq == s - 1, what=f"round {round_}")
                assert got.seq == seq - 1
                took = est.terminate(signal.SIGINT if round_ else signal.SIGTERM)
                assert took < STOP_BOUND, f"the estimator took {took:.2f} s to stop"
                assert "Traceback" not in est.stderr(), est.stderr()
            assert {m.seq for m in estimates.messages if m.seq >= start} == set(range(start, seq))
