"""Faults the estimator service must survive, seen on the wire: a hub session publishes what a
broken or hostile device (or dashboard) would, to an :class:`EstimatorService` on a peer
session, and watches the estimates and statuses it publishes."""

from __future__ import annotations

import logging

import numpy as np

from estimator import DampingEstimator, EstimatorParams
from tests.test_services_util import Watch, hub, peer, status_of, wait_subscribed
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
    # IEEE, numba's default Python error model raises ZeroDivisionError instead (from the
    # 800th sample or so here), and every later sample raised again.
    est = DampingEstimator(EstimatorParams(variant="paper", lambda_c=0.4), 1)
    peaks = []
    for _ in range(2000):
        out = est.update(0.0, 0.0)
        peaks.append(est.last_peak)
    # the paper's recursion does break down (lambda is 0/0): NaN, reported, never an exception
    assert np.isnan(out.forgetting).all() and peaks[-1] == np.inf
    est.reset()
    out = est.update(1.0, 3.0)
    assert np.isfinite(out.damping).all() and est.state_is_finite()


def test_a_held_link_is_counted_as_diverged_and_the_next_sample_estimated(caplog):
    caplog.set_level(logging.WARNING, logger="vdamp")
    with hub() as (h, ep), peer(ep) as s:
        estimates = Watch(h, "vdamp/flt1/estimate")
        statuses = Watch(h, "vdamp/flt1/status")
        params = EstimatorParams(variant="paper", lambda_c=0.4)
        with EstimatorService(s, params, status_period=0.2) as svc:
            wait_subscribed(h, wire.sample_key("flt1"))
            pub = h.declare_publisher(wire.sample_key("flt1"))
            pub.put(_sample(0, 1.0, 3.0))
            estimates.wait_for(lambda m: m.seq == 0, what="the first estimate")
            n = 2000
            for seq in range(1, n):
                pub.put(_sample(seq, 0.0, 0.0))  # the link held still, read exactly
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
