"""Faults the estimator service must survive, seen on the wire: a hub session publishes what a
broken or hostile device (or dashboard) would, to an :class:`EstimatorService` on a peer
session, and watches the estimates and statuses it publishes."""

from __future__ import annotations

import json
import logging
import time

import numpy as np

from estimator import DampingEstimator, EstimatorParams
from tests.test_services_util import (
    Watch,
    assert_stopped_cleanly,
    frozen,
    hub,
    peer,
    status_of,
    wait_subscribed,
)
from vdamp_dash import wire
from vdamp_dash.estimator_service import EstimatorService


def _sample(seq: int, v: float, tau: float) -> bytes:
    return wire.Sample(
        seq=seq,
        stamp_ns=1_700_000_000_000_000_000 + seq,
        position=[0.0],
        velocity=[v],
        torque=[tau],
        extra={"boot": "f1"},
    ).to_json()


def test_a_link_held_exactly_still_never_makes_the_kernel_raise():
    # The paper's recursion divides by sigma (eq. 20), which decays to exactly 0 when the
    # error is exactly 0 and lambda_c < 0.5 (a held link read without noise): 0/0 is NaN by
    # IEEE, numba's default Python error model raised ZeroDivisionError instead (from the
    # 800th sample or so here), and every later sample raised again. Eq. 20 now takes L = 0 at
    # eps = 0 (issue 21), so the hold leaves every output finite.
    est = DampingEstimator(EstimatorParams(variant="paper", lambda_c=0.4), 1)
    peaks = []
    for _ in range(2000):
        out = est.update(0.0, 0.0)
        peaks.append(est.last_peak)
    assert est.sigma[0] == 0.0  # the 0 / 0 case is reached
    assert np.isfinite(out.forgetting).all() and np.isfinite(peaks).all()
    out = est.update(1.0, 3.0)
    assert np.isfinite(out.damping).all() and est.state_is_finite()


def test_an_overflowing_error_is_reported_not_raised():
    # A finite torque of 1e200 squares to inf in eq. 21 and the printed recursion (which has no
    # input bounds) turns NaN: reported by the peak and the finiteness check, never an exception.
    est = DampingEstimator(EstimatorParams(variant="paper"), 1)
    est.update(1.0, 3.0)
    out = est.update(1.0, 1e200)
    assert np.isnan(out.forgetting).all() and est.last_peak == np.inf
    assert not est.state_is_finite()
    est.reset()
    out = est.update(1.0, 3.0)
    assert np.isfinite(out.damping).all() and est.state_is_finite()


def test_a_diverged_estimate_is_counted_and_the_next_sample_estimated(caplog):
    caplog.set_level(logging.WARNING, logger="vdamp")
    with hub() as (h, ep), peer(ep) as s:
        estimates = Watch(h, "vdamp/flt1/estimate")
        statuses = Watch(h, "vdamp/flt1/status")
        # order 8: phidot^15 of the largest velocity the wire takes (1e6) is 1e90, and the
        # printed recursion (no input bounds) gives an infinite damping_std
        params = EstimatorParams(variant="paper", order=8)
        with EstimatorService(s, params, status_period=0.2) as svc:
            wait_subscribed(h, wire.sample_key("flt1"))
            pub = h.declare_publisher(wire.sample_key("flt1"))
            pub.put(_sample(0, 1.0, 3.0))
            estimates.wait_for(lambda m: m.seq == 0, what="the first estimate")
            n = 2000
            for seq in range(1, n):
                # the link held still, read exactly, and one absurd but valid velocity
                pub.put(_sample(seq, 1e6 if seq == n // 2 else 0.0, 0.0))
            pub.put(_sample(n, 1.0, 3.0))
            last = estimates.wait_for(lambda m: m.seq == n, what="the estimate after the hold")
            assert np.isfinite(last.damping).all()
            st = statuses.wait_for(status_of("estimator", received=n + 1), what="the counts")
            print("counts:", dict(st.counts))
            assert st.counts["diverged"] >= 1
            assert st.counts["published"] + st.counts["diverged"] == n + 1
            dev = svc.devices["flt1"]
            assert dev.estimator is not None and dev.estimator.state_is_finite()
    assert not [r for r in caplog.records if "bug" in r.getMessage()], caplog.text


def test_state_replies_are_made_once_per_state_and_read_as_the_state():
    # A query of vdamp/D/estimator/state was answered with json.dumps(state()): 14 ms at 256
    # joints and order 8, in the receiving thread, during which no sample is estimated; ~650
    # queries/s left 132 of 1346 samples estimated. Now the reply is written by orjson from the
    # arrays (1.3 ms) and reused until the state changes.
    from vdamp_dash.estimator_service import DeviceEstimator

    dev = DeviceEstimator("flt1", EstimatorParams(order=3))
    assert dev.state_payload() is None  # no sample yet
    dev.on_sample(_sample(0, 0.7, 2.1))
    first = dev.state_payload()
    assert json.loads(first) == json.loads(json.dumps(dev.state()))  # the same numbers
    assert dev.state_payload() is first  # between two samples: made once
    dev.on_sample(_sample(0, 0.7, 2.1))  # a duplicate: the state is unchanged
    assert dev.state_payload() is first
    dev.on_sample(_sample(1, 0.8, 2.5))
    second = dev.state_payload()
    assert second is not first and json.loads(second)["seq"] == 1
    assert json.loads(second) == json.loads(json.dumps(dev.state()))
    dev.on_config(b'{"lambda_min": 0.9}')
    third = dev.state_payload()
    assert json.loads(third)["config_rev"] == 1 and json.loads(third)["params"]["lambda_min"] == 0.9


def test_a_flood_of_state_queries_gets_answers_and_the_samples_are_estimated():
    with hub() as (h, ep), peer(ep) as s:
        estimates = Watch(h, "vdamp/flt2/estimate")
        with EstimatorService(s, EstimatorParams(order=8)):
            wait_subscribed(h, wire.sample_key("flt2"))
            pub = h.declare_publisher(wire.sample_key("flt2"))
            J = 256
            for seq in range(20):
                pub.put(
                    wire.Sample(
                        seq=seq,
                        stamp_ns=1 + seq,
                        position=np.zeros(J),
                        velocity=np.full(J, 1.0 + 0.01 * seq),
                        torque=np.full(J, 3.0),
                    ).to_json()
                )
                estimates.wait_for(lambda m, q=seq: m.seq == q, what=f"the estimate of {seq}")
                replies = [list(h.get("vdamp/*/estimator/state", timeout=10)) for _ in range(5)]
                assert all(len(r) == 1 and r[0].ok is not None for r in replies)
                states = [json.loads(r[0].ok.payload.to_bytes()) for r in replies]
                assert all(st["seq"] >= seq for st in states)
            last = estimates.wait_for(lambda m: m.seq == 19, what="the last estimate")
            assert last.joints == J and last.order == 8
            (reply,) = list(h.get("vdamp/flt2/estimator/state", timeout=10))
            state = json.loads(reply.ok.payload.to_bytes())
            assert state["seq"] == 19 and np.array(state["covariance"]).shape == (J, 8, 8)


def test_a_field_name_that_is_not_valid_unicode_does_not_silence_the_status():
    # JSON's "\ud800" escape decodes to a lone surrogate, which no UTF-8 text can hold. A config
    # naming such a field was refused with the name in its reason, which became last_error: the
    # status, which must be valid Unicode, then failed to encode every second ("status not
    # published"), and the device's status was gone from the wire for good.
    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/flt3/status")
        with EstimatorService(s, status_period=0.2):
            wait_subscribed(h, wire.config_key("flt3"))
            h.put(wire.config_key("flt3"), b'{"lambda_min": 0.9}')  # (makes the device known)
            statuses.wait_for(status_of("estimator", configs=1), what="the first status")
            h.put(wire.config_key("flt3"), b'{"\\ud800": 1}')
            st = statuses.wait_for(
                status_of("estimator", configs_refused=1), what="a status after the refusal"
            )
            print("last_error:", st.last_error)
            assert st.last_error.startswith("config refused: \\ud800: not an estimator parameter")
            n = len(statuses.messages)
            statuses.wait_for(lambda m: len(statuses.messages) > n + 1, what="later statuses")


def test_a_frozen_subscriber_of_the_estimates_does_not_hold_the_stop(tmp_path):
    # A vdamp record stopped with SIGSTOP (a suspended machine, a hung process) no longer reads:
    # the estimator's BLOCK puts of estimates waited for it in Zenoh's receiving thread, holding
    # the service's lock, which the status loop and the stop waited for; then the session's
    # close waited for the link's lease: more than 10 s after SIGTERM (killed).

    from tests.test_services_util import Vdamp

    with hub() as (h, ep):
        est = Vdamp(ep, "estimator", "--log-level", "warning")
        rec = Vdamp(ep, "record", "-o", str(tmp_path / "r.mcap"), "--quiet", "--state-timeout", "0")
        sim = None
        try:
            wait_subscribed(h, wire.sample_key("flt4"))
            wait_subscribed(h, wire.estimate_key("flt4"))
            sim = Vdamp(ep, "sim", "--device", "flt4", "--joints", "64", "--log-level", "warning")
            estimates = Watch(h, wire.estimate_key("flt4"))
            estimates.wait_for(lambda m: True, what="an estimate")
            with frozen(rec.pid):
                time.sleep(4.0)  # the link to the frozen recorder fills up
                took = est.terminate()
            stderr = est.stderr()
        finally:
            for p in (sim, est, rec):
                if p is not None:
                    p.terminate()
    print(f"stopped in {took:.2f} s")
    assert_stopped_cleanly("estimator", est.proc.returncode, stderr, took)
