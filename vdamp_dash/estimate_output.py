"""What ``vdamp estimate`` writes and says, for CSV and MCAP input alike.

- :func:`estimate_columns`: the estimate's columns of the output CSV;
- :class:`SummaryBuilder`, :func:`format_summary`: the per-joint summary printed at the end
  (median damping and its spread, the torque NRMSE of eq. 30 by :func:`estimator.nrmse`, the
  samples held and rejected by the estimator);
- :func:`describe_reproduction`: how a recording was re-estimated.

Used by :mod:`vdamp_dash.estimate_cmd` and :mod:`vdamp_dash.recording.estimate_mcap`, and importing
neither of them (so that the two do not import each other).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from estimator import FIELD_NAMES, Estimate, EstimatorParams, nrmse

if TYPE_CHECKING:
    from vdamp_dash.recording.reestimate import Reestimator


def estimate_columns(order: int) -> list[str]:
    """The estimate's columns of an output CSV (CSV and MCAP input alike), for ``order`` terms."""
    return [
        "damping",
        "torque_est",
        "forgetting",
        *[f"w{j + 1}" for j in range(order)],
        "damping_std",
        "error",
        "updated",
    ]


# --------------------------------------------------------------------------------------------
# The summary
# --------------------------------------------------------------------------------------------


def rejected_samples(
    velocity: npt.NDArray[np.float64],
    torque: npt.NDArray[np.float64],
    updated: npt.NDArray[np.bool_],
    params: EstimatorParams,
) -> npt.NDArray[np.bool_]:
    """Which of the samples that did not update ``w`` (``updated`` False, the estimator's own
    output) the robust variant rejected: a non-finite velocity or torque, or one beyond
    ``v_max`` or ``tau_max`` (:mod:`estimator.rls`, safeguard 1). The others it held: the
    dead zone, ``|velocity| < v_hold`` (safeguard 2). The paper's variant updates at every
    sample, so it neither holds nor rejects any."""
    with np.errstate(invalid="ignore"):
        outside = (
            ~np.isfinite(velocity)
            | ~np.isfinite(torque)
            | (np.abs(velocity) > params.v_max)
            | (np.abs(torque) > params.tau_max)
        )
    return ~updated & outside


@dataclass(frozen=True)
class JointSummary:
    """What the summary says of one joint."""

    joint: int
    samples: int
    damping_median: float  # N·m·s/rad, over the samples with a finite damping
    damping_p25: float
    damping_p75: float
    torque_nrmse: float  # %, eq. 30, over the samples not rejected (nan if undefined)
    held: int
    rejected: int


class SummaryBuilder:
    """Collects, block by block, what the summary needs of every joint: the measured torque and
    the estimate's ``damping``, ``torque_est`` and held/rejected flags (24 bytes and 2 flags per
    sample and joint, far less than the CSV row written for it)."""

    def __init__(self) -> None:
        self._parts: dict[int, list[tuple[np.ndarray, ...]]] = {}

    def add(
        self,
        velocity: npt.NDArray[np.float64],
        torque: npt.NDArray[np.float64],
        out: Estimate,
        params: EstimatorParams,
        joints: list[int] | None = None,
    ) -> None:
        """One block: ``velocity``, ``torque`` (T, J) and the estimator's ``out`` for them, run
        with ``params``; ``joints`` are the joints of the output (default all J)."""
        vel = np.asarray(velocity, dtype=np.float64).reshape(len(out.damping), -1)
        tau = np.asarray(torque, dtype=np.float64).reshape(vel.shape)
        damping = np.asarray(out.damping).reshape(vel.shape)
        torque_est = np.asarray(out.torque_est).reshape(vel.shape)
        updated = np.asarray(out.updated, dtype=bool).reshape(vel.shape)
        rejected = rejected_samples(vel, tau, updated, params)
        held = ~updated & ~rejected
        for j in range(vel.shape[1]) if joints is None else joints:
            self._parts.setdefault(j, []).append(
                (tau[:, j], damping[:, j], torque_est[:, j], held[:, j], rejected[:, j])
            )

    def joints(self) -> list[JointSummary]:
        result = []
        for j, parts in sorted(self._parts.items()):
            tau, damping, torque_est, held, rejected = (
                np.concatenate(x) for x in zip(*parts, strict=True)
            )
            finite = damping[np.isfinite(damping)]
            p25, med, p75 = np.percentile(finite, [25, 50, 75]) if finite.size else [math.nan] * 3
            try:
                pct = nrmse(tau[~rejected], torque_est[~rejected])
            except ValueError:  # fewer than two samples, or a constant torque
                pct = math.nan
            result.append(
                JointSummary(
                    j,
                    int(tau.size),
                    float(med),
                    float(p25),
                    float(p75),
                    pct,
                    int(held.sum()),
                    int(rejected.sum()),
                )
            )
        return result


def format_summary(joints: list[JointSummary], params: EstimatorParams) -> str:
    """A table with a row per joint, and what held and rejected mean."""
    lines = [
        f"{'joint':>5}  {'damping N·m·s/rad: median (p25 to p75)':<38}  {'torque NRMSE':>12}"
        f"  {'held':>8}  {'rejected':>8}"
    ]
    for s in joints:
        damping = f"{s.damping_median:.3f} ({s.damping_p25:.3f} to {s.damping_p75:.3f})"
        pct = "n/a" if math.isnan(s.torque_nrmse) else f"{s.torque_nrmse:.2f} %"
        lines.append(f"{s.joint:>5}  {damping:<38}  {pct:>12}  {s.held:>8,}  {s.rejected:>8,}")
    if params.variant == "robust":
        lines += [
            f"held: |velocity| < v_hold = {params.v_hold:g} rad/s (w unchanged); rejected: "
            f"non-finite, |velocity| > v_max = {params.v_max:g} rad/s",
            f"or |torque| > tau_max = {params.tau_max:g} N·m (state unchanged); torque NRMSE "
            "(eq. 30) of the samples not rejected",
        ]
    else:
        lines.append("variant paper: every sample updates w (none held or rejected); NRMSE eq. 30")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# MCAP input: what the re-estimate started from
# --------------------------------------------------------------------------------------------


def describe_reproduction(session: Mapping[str, Any], device: str, r: Reestimator) -> str:
    """How ``r`` re-estimated ``device`` of a recording with ``session`` metadata, for the
    ``vdamp estimate REC.mcap`` summary: ``"with the recorded parameters and state"``, or what
    was used instead and why.

    Mirrors how :class:`vdamp_dash.recording.reestimate.Reestimator` takes the recorded state: its
    ``params`` (invalid ones give the defaults), its ``weights`` (without them, or when they do
    not fit, a fresh state), its ``seq`` (a sample number, else ignored).
    """
    states = session.get("estimator_state")
    snap = states.get(device) if isinstance(states, Mapping) else None
    have_params = device in r._recorded_params
    params_ok = have_params
    reasons: list[str] = []  # why the recorded state was (partly) ignored
    state_used = False
    if snap is not None and not isinstance(snap, Mapping):
        reasons.append(f"it is a {type(snap).__name__}, not an object")
    elif snap is not None:
        p = snap.get("params")
        if p is None:
            reasons.append("it has no params")
        elif not isinstance(p, Mapping):
            reasons.append("its params are not an object")
        else:
            try:
                EstimatorParams().replace(**{k: v for k, v in p.items() if k in FIELD_NAMES})
            except (ValueError, TypeError) as exc:
                reasons.append(f"its params are invalid ({exc})")
                params_ok = False  # recorded_params() gives the defaults for them
        seq = snap.get("seq")
        if not (isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0):
            reasons.append(f"its seq {seq!r} is not a sample number")
        unfit = f"{device}: the recorded estimator state does not fit"
        if snap.get("weights") is None:
            reasons.append("it has no weights")
        elif any(w.startswith(unfit) for w in r.warnings):
            reasons.append("its weights, covariance or sigma do not fit the device's joints")
        else:
            state_used = True
    which = "the recorded parameters" if params_ok else "the default parameters"
    if state_used:
        return f"with {which} and state" + (f" (but {'; '.join(reasons)})" if reasons else "")
    if snap is None:
        why = "no estimator state was recorded" + ("" if have_params else ", nor parameters")
        return f"with {which} only, from a fresh state ({why})"
    return (
        f"with {which} only, from a fresh state (the recorded estimator state was ignored: "
        f"{'; '.join(reasons)})"
    )
