"""SimService and EstimatorService inside one process (as ``vdamp demo`` runs them), seen on
the wire by a hub session: references, excitation, configs, the state queryable, statuses."""

from __future__ import annotations

import json
import time

import numpy as np

import sim as sim_module
from estimator import EstimatorParams
from tests.test_services_util import TIMEOUT, Watch, hub, peer, status_of
from vdamp_dash import wire
from vdamp_dash.estimator_service import EstimatorService, state_key
from vdamp_dash.sim_service import SimService, excitation_key


def _get_state(session, selector):
    replies = list(session.get(selector, timeout=5.0))
    return [json.loads(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]


def test_sim_and_estimator_sharing_one_session():
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/sim1/sample")
        estimates = Watch(h, "vdamp/sim1/estimate")
        statuses = Watch(h, "vdamp/sim1/status")
        est = EstimatorService(s, EstimatorParams(), status_period=0.25)
        sim = SimService(s, "sim1", joints=2, rate=500.0, seed=3, status_period=0.25)
        with est, sim:
            first = estimates.wait_for(lambda m: True, what="an estimate")
            sim_status = statuses.wait_for(status_of("sim"))
            assert sim_status.extra["reference"] == {"profile": "constant", "value": 3.0}
            assert sim_status.extra["excitation"]["kind"] == "manual"
            assert sim_status.extra["references"] == [{"profile": "constant", "value": 3.0}] * 2
            assert first.joints == 2 and first.config_rev == 0

            # a reference from the wire: applied from the next sample on, for good
            h.put(wire.reference_key("sim1"), wire.Reference("constant", {"value": 5.0}).to_json())
            changed = samples.wait_for(lambda m: m.damping_ref[0] == 5.0, what="damping_ref 5")
            later = samples.wait_for(lambda m: m.seq > changed.seq + 50)
            assert all(
                np.all(m.damping_ref == 5.0) for m in samples.messages if m.seq >= changed.seq
            )
            # the sim computes samples ahead and rewinds for the change: what it published is
            # what a rig given the same reference at the same sample makes
            offline = sim_module.Rig(None, 2, 3, 500.0)
            pre = offline.run(changed.seq)
            offline.set_reference({"profile": "constant", "value": 5.0})
            post = offline.run(later.seq + 1 - changed.seq)
            got = {m.seq: m for m in samples.messages}
            for k in range(max(0, changed.seq - 60), later.seq + 1):
                if k in got:
                    ref = pre if k < changed.seq else post
                    i = k if k < changed.seq else k - changed.seq
                    np.testing.assert_array_equal(got[k].torque, ref.torque[i])
                    np.testing.assert_array_equal(got[k].position, ref.position[i])
            # refused: out of range (wire), a joint the rig does not have (sim); 5 is kept
            h.put(wire.reference_key("sim1"), b'{"profile": "constant", "value": 500}')
            h.put(wire.reference_key("sim1"), b'{"profile": "sine", "mean": 3, "amplitude": 1, '
                  b'"frequency": 0.5, "joint": 7}')  # fmt: skip
            refused = statuses.wait_for(
                status_of("sim", references_rejected=2), what="refused references"
            )
            assert refused.last_error.startswith("reference refused: joint")
            assert refused.extra["reference"] == {"profile": "constant", "value": 5.0}
            assert samples.wait_for(lambda m: m.seq > later.seq + 20).damping_ref.tolist() == [5, 5]

            # excitation over the extension key; fields left out keep their values
            h.put(excitation_key("sim1"), b'{"kind": "sine", "frequency": 0.25}')
            h.put(excitation_key("sim1"), b'{"amplitude": -1}')
            exc = statuses.wait_for(
                status_of("sim", excitations=1, excitations_rejected=1), what="excitations"
            )
            assert exc.extra["excitation"]["kind"] == "sine"
            assert exc.extra["excitation"]["frequency"] == 0.25
            assert exc.extra["excitation"]["amplitude"] == 0.6
            assert "amplitude" in exc.last_error

            # configs: a refused one keeps the parameters; an accepted one bumps config_rev
            h.put(wire.config_key("sim1"), b'{"lambda_min": 1.5}')
            st = statuses.wait_for(status_of("estimator", configs_refused=1))
            assert st.last_error.startswith("config refused: lambda_min")
            assert st.params["lambda_min"] == 0.95
            h.put(wire.config_key("sim1"), wire.Config({"lambda_min": 0.9}).to_json())
            e1 = estimates.wait_for(lambda m: m.config_rev == 1, what="config_rev 1")
            assert e1.seq > first.seq

            # the state, for the recorder
            (state,) = _get_state(h, "vdamp/*/estimator/state")
            assert state["device"] == "sim1" and state["seq"] >= e1.seq
            assert state["params"]["lambda_min"] == 0.9 and state["config_rev"] == 1
            assert np.array(state["covariance"]).shape == (2, 2, 2)
            assert len(state["weights"]) == len(state["sigma"]) == len(state["last_v"]) == 2
            assert _get_state(h, state_key("other")) == []
            h.put(wire.config_key("sim1"), b'{"reset": true}')
            estimates.wait_for(lambda m: m.config_rev == 2, what="config_rev 2")
        t0 = time.monotonic()
        # stopped: the services undeclared everything (no more samples or estimates)
        n = len(samples.messages), len(estimates.messages)
        time.sleep(0.3)
        assert (len(samples.messages), len(estimates.messages)) == n
        assert time.monotonic() - t0 < TIMEOUT
        assert est.error is None and sim.error is None

    # every estimate answers a sample that was published, in order, one each
    seqs = [m.seq for m in estimates.messages]
    assert seqs == sorted(set(seqs))
    assert set(seqs) <= {m.seq for m in samples.messages}
    final = [m for m in statuses.messages if isinstance(m, wire.Status)]
    est_final = [m for m in final if m.service == "estimator"][-1]
    assert est_final.counts["published"] >= len(seqs) - 1
    assert est_final.counts["rejected"] == 0


def test_estimator_keeps_devices_apart_and_one_device_filter():
    with hub() as (h, ep), peer(ep) as s1, peer(ep) as s2:
        est_all = EstimatorService(s1, status_period=0.2)
        est_one = EstimatorService(s2, device="devB", status_period=0.2)
        statuses = Watch(h, "vdamp/*/status")
        with est_all, est_one:
            time.sleep(0.5)
            for dev, J in (("devA", 1), ("devB", 3)):
                for k in range(3):
                    sample = wire.Sample(
                        seq=k, stamp_ns=k, position=np.zeros(J), velocity=np.full(J, 0.5 + k),
                        torque=np.full(J, 1.5 + 3 * k),
                    )  # fmt: skip
                    h.put(wire.sample_key(dev), sample.to_json())
            statuses.wait_for(lambda m: m.device == "devA" and m.counts["published"] == 3)
            statuses.wait_for(lambda m: m.device == "devB" and m.counts["published"] == 3)
        devices = {(m.device, m.extra["joints"]) for m in statuses.messages if m.counts["received"]}
        assert devices == {("devA", 1), ("devB", 3)}
        assert set(est_one.devices) == {"devB"} and set(est_all.devices) == {"devA", "devB"}
