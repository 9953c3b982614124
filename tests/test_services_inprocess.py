"""SimService and EstimatorService inside one process (as ``vdamp demo`` runs them), seen on
the wire by a hub session: references, excitation, configs, the state queryable, statuses."""

from __future__ import annotations

import json
import threading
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
            # a sine of amplitude and offset 1e308 once overflowed the rig for good: refused
            h.put(excitation_key("sim1"), b'{"kind": "sine", "amplitude": 1e308, "offset": 1e308}')
            exc = statuses.wait_for(status_of("sim", excitations_rejected=2), what="refused")
            assert "amplitude: must be at most 10" in exc.last_error
            assert exc.extra["excitation"]["amplitude"] == 0.6
            at = samples.messages[-1].seq
            samples.wait_for(lambda m: m.seq > at + 100, what="samples after it")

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
            n = EstimatorParams().order
            assert np.array(state["covariance"]).shape == (2, n, n)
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


def _sample(seq: int, boot: str | None = None, joints: int = 1) -> bytes:
    v = 0.5 + (seq % 7) * 0.1
    s = wire.Sample(
        seq=seq, stamp_ns=1 + seq % 1000, position=np.zeros(joints), velocity=np.full(joints, v),
        torque=np.full(joints, 3 * v), extra={} if boot is None else {"boot": boot},
    )  # fmt: skip
    return s.to_json()


def test_made_up_devices_in_configs_do_not_lock_real_ones_out():
    from vdamp_dash.estimator_service import MAX_DEVICES

    with hub() as (h, ep), peer(ep) as s:
        est = EstimatorService(s, status_period=0.2)
        estimates = Watch(h, "vdamp/realdev/estimate")
        with est:
            time.sleep(0.5)
            for i in range(MAX_DEVICES + 20):  # junk: refused, no device made
                h.put(f"vdamp/junk{i}/estimator/config", b"garbage")
            h.put("vdamp/probe/estimator/config", b'{"rho": 100}')  # (after the junk: in order)
            deadline = time.monotonic() + TIMEOUT
            while "probe" not in est.devices and time.monotonic() < deadline:
                time.sleep(0.05)
            assert set(est.devices) == {"probe"}  # a valid config makes a device known
            for i in range(MAX_DEVICES + 20):  # valid configs on made-up names fill the table
                h.put(f"vdamp/cfg{i}/estimator/config", b'{"rho": 100}')
            while len(est.devices) < MAX_DEVICES and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            assert len(est.devices) == MAX_DEVICES
            # a device that publishes samples still gets estimated (a config-only one is forgotten)
            for k in range(5):
                h.put(wire.sample_key("realdev"), _sample(k))
            estimates.wait_for(lambda m: m.seq == 4, what="the real device's estimate")
            assert "realdev" in est.devices and len(est.devices) == MAX_DEVICES
        assert est.error is None


def test_junk_samples_on_made_up_devices_do_not_lock_real_ones_out(caplog):
    from vdamp_dash.estimator_service import MAX_DEVICES

    with hub() as (h, ep), peer(ep) as s:
        est = EstimatorService(s, status_period=0.2)
        estimates = Watch(h, "vdamp/realdev/estimate")
        with caplog.at_level("WARNING", logger="vdamp.estimator"), est:
            time.sleep(0.5)
            h.put(wire.sample_key("good"), _sample(0))  # estimated: never forgotten
            h.put(wire.sample_key("debug"), b"wrong format")  # its samples rejected so far
            for i in range(MAX_DEVICES + 20):  # every name a device, its samples all rejected
                h.put(wire.sample_key(f"junk{i}"), b"junk")
                if i % 50 == 0:  # the device being debugged keeps sending
                    h.put(wire.sample_key("debug"), b"wrong format")
            deadline = time.monotonic() + TIMEOUT
            while len(est.devices) < MAX_DEVICES and time.monotonic() < deadline:
                time.sleep(0.05)
            time.sleep(0.3)
            assert len(est.devices) == MAX_DEVICES and "good" in est.devices
            for k in range(5):
                h.put(wire.sample_key("realdev"), _sample(k))
            estimates.wait_for(lambda m: m.seq == 4, what="the real device's estimate")
            assert {"realdev", "good"} <= set(est.devices) and len(est.devices) == MAX_DEVICES
            # the junk whose last sample is the oldest went first, not the device still sending
            assert "debug" in est.devices and est.devices["debug"].counts["rejected"] == 7
        assert est.error is None
        assert "forgot device" in caplog.text and "1 sample, none estimated" in caplog.text


def test_extreme_seq_jumps_and_flapping_boots_neither_stop_statuses_nor_flood_the_log(caplog):
    with hub() as (h, ep), peer(ep) as s:
        est = EstimatorService(s, status_period=0.2)
        statuses = Watch(h, "vdamp/*/status")
        with caplog.at_level("WARNING", logger="vdamp.estimator"), est:
            time.sleep(0.5)
            for seq in (0, 2**63 - 1, 0, 2**63 - 1, 0):  # each valid; gaps add up beyond int64
                h.put(wire.sample_key("jumpy"), _sample(seq))
            # two publishers on one device name (or a flapping boot id): a restart each sample
            for k in range(300):
                h.put(wire.sample_key("twins"), _sample(k // 2, boot="ab"[k % 2]))
            for k in range(300):  # and a joint count that changes at every sample
                h.put(wire.sample_key("shifty"), _sample(k, joints=1 + k % 2))
            jumpy = statuses.wait_for(
                lambda m: m.device == "jumpy" and m.counts["received"] == 5, what="jumpy's status"
            )
            twins = statuses.wait_for(
                lambda m: m.device == "twins" and m.counts["received"] == 300, what="twins' status"
            )
            shifty = statuses.wait_for(
                lambda m: m.device == "shifty" and m.counts["received"] == 300, what="a status"
            )
            later = statuses.wait_for(lambda m: m.device == "jumpy" and m.stamp_ns > jumpy.stamp_ns)
        assert jumpy.counts["missing"] == later.counts["missing"] == wire.INT64_MAX  # saturated
        assert twins.counts["restarts"] == 299
        assert shifty.counts["joints_changed"] == 299
        lines = [r.getMessage() for r in caplog.records]
        assert sum("twins" in line for line in lines) <= 3, lines[:10]
        assert sum("shifty" in line for line in lines) <= 3, lines[:10]
        assert not any("status not published" in line for line in lines)


def test_a_flood_of_excitation_changes_ends_on_the_last_one():
    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/flood1/status")
        sim = SimService(s, "flood1", rate=1000.0, status_period=0.2)
        with sim:
            statuses.wait_for(status_of("sim"), what="the sim's status")
            n = 300
            for k in range(n):  # faster than the sim applies them: some wait, some go
                h.put(excitation_key("flood1"), b'{"kind": "sine", "amplitude": %.3f}' % (k / n))
            done = statuses.wait_for(
                lambda m: m.extra.get("excitation", {}).get("amplitude") == 0.997,  # (n - 1) / n
                what="the last excitation applied",
            )
            time.sleep(0.5)
            last = statuses.wait_for(lambda m: m.stamp_ns > done.stamp_ns, what="a later status")
        c = last.counts
        # every change is applied, or merged into the one after it: none vanishes
        assert c["excitations"] + c["excitations_merged"] == n, c
        assert c["excitations_rejected"] == c["excitations_dropped"] == 0, c
        assert last.extra["excitation"]["amplitude"] == 0.997


def test_a_flood_merges_the_oldest_waiting_changes_keeping_every_field():
    """With nothing applying them (the rig's thread stalled), 200 partial changes: at most 64
    wait, and applying those gives what applying all 200 in order gives."""
    import types
    from functools import reduce

    from vdamp_dash.sim_service import MAX_PENDING_EXCITATIONS

    with hub() as (h, ep), peer(ep) as s:
        sim = SimService(s, "flood2")  # not started: nothing applies the changes
        sent = []
        for k in range(200):
            # (fields set only by the oldest changes: what dropping them would lose)
            field = f"early{k}" if k < 10 else ("amplitude", "frequency", "offset")[k % 3]
            sent.append({field: round(0.001 * k, 3)})
            if k == 20:
                sent.append("not an object")
            for change in sent[len(sent) - (2 if k == 20 else 1) :]:
                data = json.dumps(change).encode()
                sim._on_excitation(
                    types.SimpleNamespace(payload=types.SimpleNamespace(to_bytes=lambda d=data: d))
                )
        waiting = [json.loads(d) for d in sim._excitations]
        assert len(waiting) == MAX_PENDING_EXCITATIONS
        objects = [c for c in sent if isinstance(c, dict)]
        assert reduce(lambda a, b: {**a, **b}, waiting) == reduce(lambda a, b: {**a, **b}, objects)
        assert waiting[-1] == sent[-1]  # the newest is never touched
        assert sim.counts["excitations_dropped"] == 1  # the one that is not an object
        assert sim.counts["excitations_merged"] == len(sent) - 1 - MAX_PENDING_EXCITATIONS


def test_the_sims_blocks_and_encoding_are_computed_off_the_publishing_thread():
    """A block of the rig takes milliseconds with many joints; computed on the thread that
    publishes, it made the samples due meanwhile late (10 % of them at J = 100). They are
    computed by a thread of their own, which also applies the live changes."""
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/thr1/sample")
        sim = SimService(s, "thr1", joints=3, rate=1000.0, seed=2)
        where: dict[str, set[str]] = {"block": set(), "change": set(), "publish": set()}

        def spy(name, fn):
            def wrapped(*args, **kwargs):
                where[name].add(threading.current_thread().name)
                return fn(*args, **kwargs)

            return wrapped

        sim.rig._compute = spy("block", sim.rig._compute)
        sim.rig.set_reference = spy("change", sim.rig.set_reference)
        with sim:
            samples.wait_for(lambda m: m.seq > 450, what="three blocks of samples")
            pub = sim._pub
            pub.put_encoded = spy("publish", pub.put_encoded)
            h.put(wire.reference_key("thr1"), wire.Reference("constant", {"value": 4.0}).to_json())
            changed = samples.wait_for(lambda m: m.damping_ref[0] == 4.0, what="damping_ref 4")
            samples.wait_for(lambda m: m.seq > changed.seq + 250, what="samples after it")
    assert where["block"] == where["change"] == {"vdamp-sim-compute-thr1"}, where
    assert where["publish"] == {"vdamp-sim-thr1"}, where
