"""Recordings for the tests of recording, replay and reports: a simulated session written to MCAP.

:func:`session_messages` plays the part of the live system without Zenoh: the simulator's samples
(``sim.simulate``), estimates from a :class:`estimator.DampingEstimator` run as the estimator
service runs it (configs applied a few samples after they were received, ``config_rev`` counted),
references and status. :func:`write_session` writes them with the recorder's writer, so the
tests read real MCAP files.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from estimator import DampingEstimator, EstimatorParams
from vdamp_dash import mcap_io, wire

T0 = 1_765_000_000_000_000_000


@dataclass
class Session:
    """What :func:`session_messages` made: the messages in receive order and the ground truth."""

    messages: list[tuple[str, bytes, int]]  # topic, payload, receive time (ns)
    snapshot: dict | None
    estimates: list[wire.Estimate] = field(default_factory=list)
    first_recorded_seq: int = 0


def estimator_state(est: DampingEstimator, seq: int, rev: int) -> dict:
    """What the estimator service's ``vdamp/D/estimator/state`` queryable answers."""
    return {
        "seq": seq,
        "params": est.params.to_dict(),
        "config_rev": rev,
        "weights": est.weights.tolist(),
        "covariance": est.covariance.tolist(),
        "sigma": est.sigma.tolist(),
        "last_v": est._last_v.tolist(),
        "band": est.get_state().band.tolist(),
        "torque": est.get_state().torque.tolist(),
    }


def session_messages(
    duration: float = 4.0,
    joints: int = 1,
    seed: int = 0,
    device: str = "rig1",
    record_from: float = 1.0,
    configs: dict[float, wire.Config] | None = None,
    apply_delay: int = 5,
    reference: dict | None = None,
    params: EstimatorParams | None = None,
) -> Session:
    """A simulated session; the recorder is taken to start at ``record_from`` seconds.

    ``configs`` maps times (s) to configs: each is recorded at that time and applied by the
    estimator ``apply_delay`` samples later (as a service's queue would), or earlier when
    negative (the estimator got it before the recorder did).
    """
    from sim import simulate

    reference = reference or {"profile": "eq31"}
    r = simulate(duration, joints=joints, seed=seed, reference=reference)
    est = DampingEstimator(params or EstimatorParams(), joints)
    rev = 0
    cfg_at = {int(round(t * 1000)): c for t, c in (configs or {}).items()}
    apply_at = {k + apply_delay: c for k, c in cfg_at.items()}
    start_k = int(round(record_from * 1000))
    out: list[tuple[str, bytes, int]] = []
    snapshot = None
    estimates = []
    ref = wire.Reference.from_dict(reference)
    for k in range(r.t.size):
        t_ns = T0 + k * 1_000_000
        recording = k >= start_k
        if k == start_k:
            snapshot = estimator_state(est, k - 1, rev) if k else None
            out.append((wire.reference_key(device), ref.to_json(), t_ns))
        if k in cfg_at and recording:
            out.append((wire.config_key(device), cfg_at[k].to_json(), t_ns + 1))
        if k in apply_at:
            c = apply_at[k]
            est.set_params(**c.params)
            if c.reset:
                est.reset()
            rev += 1
        s = wire.Sample(
            seq=int(r.seq[k]),
            stamp_ns=t_ns,
            position=r.position[k],
            velocity=r.velocity[k],
            torque=r.torque[k],
            normal_force=r.normal_force[k],
            damping_ref=r.damping_ref[k],
            true_damping=r.true_damping[k],
            saturated=r.saturated[k],
        )
        o = est.update(s.velocity, s.torque)
        e = wire.Estimate(
            seq=s.seq,
            stamp_ns=s.stamp_ns,
            damping=o.damping,
            torque_est=o.torque_est,
            forgetting=o.forgetting,
            weights=o.weights,
            damping_std=o.damping_std,
            updated=o.updated,
            config_rev=rev,
            error=o.error,
        )
        if recording:
            out.append((wire.sample_key(device), s.to_json(), t_ns + 200_000))
            out.append((wire.estimate_key(device), e.to_json(), t_ns + 400_000))
            estimates.append(e)
            if k % 1000 == 0:
                st = wire.Status(
                    service="estimator",
                    device=device,
                    stamp_ns=t_ns,
                    pid=1,
                    rate_hz=1000.0,
                    counts={"received": k},
                    uptime_s=k / 1000,
                    params={"order": est.params.order, "variant": est.params.variant},
                )
                out.append((wire.status_key(device), st.to_json(), t_ns + 500_000))
    return Session(out, snapshot, estimates, start_k)


def write_session(path, session: Session, device: str = "rig1", finish: bool = True) -> None:
    """Write ``session`` as the recorder would (``finish=False``: as if it was killed)."""
    meta = {"format": mcap_io.SESSION_FORMAT, "devices": json.dumps([device])}
    if session.snapshot is not None:
        meta[f"estimator_state.{device}"] = json.dumps(session.snapshot)
    t = [0.0]
    with open(path, "wb") as fh:
        w = mcap_io.RecordingWriter(fh, fsync=False, clock=lambda: t[0])
        w.start(meta)
        for topic, data, log_time in session.messages:
            t[0] = (log_time - T0) / 1e9
            w.write(topic, data, log_time, mcap_io.stamp_of(data))
        if finish:
            w.finish({"end_time_ns": str(session.messages[-1][2])})
        else:
            w.flush()


def damping_of(payloads: list[bytes]) -> np.ndarray:
    return np.array([wire.decode_estimate(p).damping for p in payloads])


def test_a_session_has_samples_and_estimates_in_order():
    s = session_messages(duration=1.2, record_from=1.0)
    kinds = [t.rsplit("/", 1)[-1] for t, _, _ in s.messages]
    assert kinds[:3] == ["reference", "sample", "estimate"]
    assert [m[2] for m in s.messages] == sorted(m[2] for m in s.messages)
    assert s.snapshot is not None and s.snapshot["seq"] == 999
