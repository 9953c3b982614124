"""One device policy: what is done with a device's samples and configs, live and re-estimated.

``vdamp estimator`` (its sans-IO core :class:`DeviceEstimator`, here) and re-estimation
(:class:`vdamp_dash.recording.reestimate.Reestimator`, which runs the same rules on blocks of
recorded samples) take each rule from this module:

rejection
    A sample is decoded by the wire (:func:`vdamp_dash.wire.read_sample`); one it refuses is
    ``rejected`` and not estimated. Re-estimation may read only the fields the recursion needs
    (:func:`read_motion`) of a sample whose recorded estimate shows the service accepted it.
joint count
    A sample with another joint count than the last one the wire accepted starts a fresh
    estimator and a fresh sequence (:func:`joint_count_changed`).
sequence
    :func:`admit` (the common case, the next ``seq``, without a call; else
    :meth:`vdamp_dash.live.service.SeqTracker.check`): the first, the next, a gap and a restart are
    accepted (:data:`ACCEPTED`), a duplicate and a late sample ignored; :func:`admit_run` takes
    a run of samples that simply continue the sequence at once.
restart
    A device restart (:attr:`Seq.RESTART`) resets the estimator.
divergence
    An estimate with a number that is not finite (or a state that is not: :func:`all_finite`)
    is no estimate: the estimator is reset.
clipping and encoding
    An estimate's numbers beyond their bounds (``wire.ESTIMATE_BOUNDS``: ``LIMIT_ESTIMATE``,
    and 0 below for ``damping_std``) are written as that bound (:func:`encode_estimate` for one
    sample, :func:`encode_estimates` for a block: the same bytes, those of
    :meth:`vdamp_dash.wire.Estimate.to_json` with floats shortest-exact).
configs
    :func:`apply_config`: the parameters replaced (``EstimatorParams`` names a bad field, and a
    refused config changes nothing), the estimator's reset if the config asks; every applied
    config is a new revision, ``config_rev``, which each later estimate carries.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import deque
from collections.abc import Sequence
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
import numpy.typing as npt
import orjson

from estimator import DampingEstimator, EstimatorParams
from estimator import Estimate as BlockEstimate
from vdamp_dash import wire
from vdamp_dash.live.service import (
    RESTART_GAP,
    LatencyStats,
    RateLimitedLog,
    RateMeter,
    Seq,
    SeqTracker,
    change_log,
    make_status,
)

log = logging.getLogger("vdamp.estimator")

#: the verdicts of :func:`admit` whose sample is estimated
ACCEPTED = frozenset((Seq.FIRST, Seq.NEXT, Seq.GAP, Seq.RESTART))

_E = wire.LIMIT_ESTIMATE

# --------------------------------------------------------------------------------------------
# Reading a sample
# --------------------------------------------------------------------------------------------

read_sample = wire.read_sample

_Int = Annotated[int, msgspec.Meta(ge=0, le=wire.INT64_MAX)]
_Motion = Annotated[
    list[Annotated[float, msgspec.Meta(ge=-wire.LIMIT_MOTION, le=wire.LIMIT_MOTION)]],
    msgspec.Meta(min_length=1, max_length=wire.MAX_JOINTS),
]


class MotionSample(msgspec.Struct):
    """What the recursion needs of a sample (other fields skipped, not checked): for samples
    whose recorded estimate shows the service accepted them."""

    seq: _Int
    stamp_ns: _Int
    velocity: _Motion
    torque: _Motion
    v: Literal[1] = 1
    boot: Any = None


#: decodes a :class:`MotionSample` (``boot`` as sent: see :func:`read_motion`)
motion_decoder = msgspec.json.Decoder(MotionSample)


def read_motion(data: bytes) -> MotionSample | None:
    """A sample's :class:`MotionSample`, with ``boot`` as the wire reads it (a string, an
    integer as its digits, else None); None when it does not decode so (or its velocity and
    torque differ in length): the wire's decoder then has the last word."""
    try:
        s = motion_decoder.decode(data)
    except (msgspec.ValidationError, msgspec.DecodeError):
        return None
    if len(s.velocity) != len(s.torque):
        return None
    b = s.boot
    s.boot = b if type(b) is str else str(b) if type(b) is int else None
    return s


# --------------------------------------------------------------------------------------------
# The sequence and the joint count
# --------------------------------------------------------------------------------------------


def joint_count_changed(tracker: SeqTracker, before: int | None, joints: int) -> bool:
    """Whether a sample of ``joints`` joints, after one of ``before`` (None: none yet), starts
    afresh; if so the sequence starts afresh too (``tracker`` reset)."""
    changed = before is not None and joints != before
    if changed:
        tracker.reset()
    return changed


def admit(tracker: SeqTracker, seq: int, boot: str | None) -> tuple[Seq, int]:
    """:meth:`SeqTracker.check` of a sample, the next ``seq`` of the same boot without the
    call; returns ``(verdict, missing)``. The sample is estimated if ``verdict in ACCEPTED``."""
    last = tracker.last
    if last is not None and seq == last + 1 and (boot is None or tracker.boot in (None, boot)):
        tracker.last = seq  # Seq.NEXT, the common case
        if boot is not None:
            tracker.boot = boot
        return Seq.NEXT, 0
    return tracker.check(seq, boot)


def admit_run(tracker: SeqTracker, joints: int | None, samples: Sequence[Any]) -> bool:
    """Whether decoded ``samples`` (with ``seq``, ``boot``, ``velocity``, ``torque``) are each
    the next of the sequence, of ``joints`` joints and one boot id (a string or None); if so
    they are all admitted (``tracker`` moved past them), as :func:`admit` one by one would.
    Else nothing changes (take them one by one)."""
    last, n = tracker.last, len(samples)
    if last is None or joints is None or not n:
        return False
    if [s.seq for s in samples] != list(range(last + 1, last + 1 + n)):
        return False
    boots = [s.boot for s in samples]
    b0 = boots[0]
    if boots.count(b0) != n or (
        b0 is not None and (type(b0) is not str or tracker.boot not in (None, b0))
    ):
        return False
    if not all(len(s.velocity) == joints == len(s.torque) for s in samples):
        return False
    tracker.last = last + n
    if b0 is not None:
        tracker.boot = b0
    return True


# --------------------------------------------------------------------------------------------
# Configs
# --------------------------------------------------------------------------------------------


def apply_config(
    params: EstimatorParams, est: DampingEstimator | None, cfg: wire.Config
) -> EstimatorParams:
    """The parameters after config ``cfg``, set on ``est`` (reset if ``cfg.reset``) if there is
    one. Raises ValueError naming the field (nothing changed) if they are refused."""
    new = params.replace(**cfg.params)
    if est is not None:
        est.set_params(new)
        if cfg.reset:
            est.reset()
    return new


# --------------------------------------------------------------------------------------------
# Divergence, clipping and encoding
# --------------------------------------------------------------------------------------------


def all_finite(out: BlockEstimate, est: DampingEstimator) -> bool:
    """Whether a block's outputs and the estimator's covariance are all finite (else the
    estimator diverged in the block)."""
    return bool(
        np.isfinite(out.damping).all()
        and np.isfinite(out.torque_est).all()
        and np.isfinite(out.forgetting).all()
        and np.isfinite(out.damping_std).all()
        and np.isfinite(out.error).all()
        and np.isfinite(out.weights).all()
        and np.isfinite(est.covariance).all()
    )


#: the estimate's numbers that are clipped to their bounds (``wire.ESTIMATE_BOUNDS``), in the
#: order :func:`encode_estimate` takes them
_CLIPPED = ("damping", "torque_est", "weights", "damping_std", "error")


def _clipped(name: str, x: np.ndarray) -> np.ndarray:
    """``x`` within the bounds of estimate field ``name`` (``wire.ESTIMATE_BOUNDS``): the
    number beyond a bound is written as that bound (NaN stays NaN). Copied only if needed."""
    lo, hi = wire.ESTIMATE_BOUNDS[name]
    if x.size and not (x.min() >= lo and x.max() <= hi):
        x = np.clip(x, lo, hi)
    return x


def encode_estimate(
    seq: int, stamp_ns: int, out: Any, config_rev: int, peak: float | None = None
) -> bytes | None:
    """The payload of an :class:`estimator.Estimate` of one sample (arrays of shape (J,)).

    Floats are written shortest-exact (:func:`vdamp_dash.wire.estimate_payload_arrays`, the
    numbers of :meth:`vdamp_dash.wire.Estimate.to_json`); numbers beyond their bounds
    (:func:`_clipped`) are written as that bound (a diverging paper-variant estimator shows
    ``1e12``). None if a number is not finite (the estimator diverged).

    ``peak``: the largest magnitude among the numbers to bound, if known
    (``DampingEstimator.last_peak``); within the bound, nothing needs checking.
    """
    d, t, f, w = out.damping, out.torque_est, out.forgetting, out.weights
    s, u, e = out.damping_std, out.updated, out.error
    if peak is None or not peak <= _E:
        bounded = (d, t, w, s, e)
        if not all(np.isfinite(x).all() for x in bounded) or not np.isfinite(f).all():
            return None
        d, t, w, s, e = (_clipped(n, x) for n, x in zip(_CLIPPED, bounded, strict=True))
    return wire.estimate_payload_arrays(seq, stamp_ns, d, t, f, w, s, u, config_rev, e)


def valid_rows(out: BlockEstimate) -> npt.NDArray[np.bool_]:
    """Rows (samples) of a block that make a valid estimate once clipped: every number finite,
    the forgetting factor in (0, 1]."""
    ok = np.all(np.isfinite(out.damping), axis=1)
    ok &= np.all(np.isfinite(out.torque_est), axis=1)
    ok &= np.all((out.forgetting > 0.0) & (out.forgetting <= 1.0), axis=1)
    ok &= np.all(np.isfinite(out.damping_std), axis=1)
    ok &= np.all(np.isfinite(out.error), axis=1)
    ok &= np.all(np.isfinite(out.weights), axis=(1, 2))
    return ok


def encode_estimates(
    seq: Sequence[int], stamp_ns: Sequence[int], out: BlockEstimate, config_rev: int
) -> list[bytes | None]:
    """The estimate payloads of a block: the bytes :func:`encode_estimate` gives each row
    (:func:`wire.estimate_payloads`), numbers clipped alike (:func:`_clipped`).

    A row that is not valid (:func:`valid_rows`) is ``None``.
    """
    ok = valid_rows(out)
    payloads: list[bytes | None] = list(
        wire.estimate_payloads(
            seq,
            stamp_ns,
            _clipped("damping", out.damping),
            _clipped("torque_est", out.torque_est),
            out.forgetting,
            _clipped("weights", out.weights),
            _clipped("damping_std", out.damping_std),
            out.updated,
            config_rev,
            _clipped("error", out.error),
        )
    )
    if not ok.all():
        for k in np.flatnonzero(~ok).tolist():
            payloads[k] = None
    return payloads


# --------------------------------------------------------------------------------------------
# The live estimator of one device
# --------------------------------------------------------------------------------------------


class DeviceEstimator:
    """One device's estimator and bookkeeping, without I/O (``vdamp estimator``'s sans-IO core).

    Parameters
    ----------
    device : str
        The device name.
    params : EstimatorParams
        Initial parameters (changed by :meth:`on_config`).
    restart_gap : int
        See :class:`vdamp_dash.live.service.SeqTracker`.
    problems : RateLimitedLog, optional
        Where problems are logged without flooding.

    The estimator itself is created at the first sample, when the number of joints is known,
    and created afresh when a sample arrives with another number of joints.
    """

    def __init__(
        self,
        device: str,
        params: EstimatorParams,
        restart_gap: int = RESTART_GAP,
        problems: RateLimitedLog | None = None,
    ) -> None:
        self.device = device
        self.params = params
        self.config_rev = 0
        self.estimator: DampingEstimator | None = None
        self.tracker = SeqTracker(restart_gap)
        self.counts: dict[str, int] = {
            "received": 0,
            "published": 0,
            "dropped": 0,
            "rejected": 0,
            "duplicate": 0,
            "out_of_order": 0,
            "missing": 0,
            "restarts": 0,
            "joints_changed": 0,
            "configs": 0,
            "configs_refused": 0,
            "diverged": 0,
        }
        self.last_error: str | None = None
        self.last_received = -math.inf  # time.monotonic() of the last sample
        self.last_seq: int | None = None
        self.last_stamp_ns: int | None = None
        self.latency = LatencyStats()
        self.rate = RateMeter()
        self._problems = problems or RateLimitedLog(log)
        #: the boot ids of the device's earlier runs (the last few)
        self._boots_before: deque[str] = deque(maxlen=4)
        self._changes = change_log(log)
        #: the payload of the state reply, until the state changes (see state_payload)
        self._state_body: bytes | None = None

    @property
    def joints(self) -> int | None:
        return None if self.estimator is None else self.estimator.joints

    def _problem(self, kind: str, message: str) -> None:
        self.last_error = f"{kind}: {message}"
        self._problems.warning(f"{self.device}: {kind}", message)

    # -- samples --------------------------------------------------------------------------------

    def on_sample(self, payload: Any) -> bytes | None:
        """Estimate one sample payload; returns the estimate payload, or None if there is none.

        None means the sample was rejected, a duplicate, late (out of order), or made the
        estimator diverge (it is then reset); each is counted and logged.
        """
        counts = self.counts
        counts["received"] += 1
        self.last_received = time.monotonic()
        try:
            sample = read_sample(payload)
        except wire.WireError as exc:
            counts["rejected"] += 1
            self._problem("rejected sample", str(exc))
            return None
        est = self.estimator
        if est is None or joint_count_changed(self.tracker, est.joints, sample.joints):
            if est is not None:
                counts["joints_changed"] += 1
                self._problems.warning(
                    f"{self.device}: joint count changed",
                    f"{sample.joints} joints instead of {est.joints}: a fresh estimator",
                )
            est = self.estimator = DampingEstimator(self.params, sample.joints)
            self._state_body = None
        boot_before = self.tracker.boot
        verdict, missing = admit(self.tracker, sample.seq, sample.boot)
        if verdict is Seq.NEXT:
            pass
        elif verdict is Seq.GAP:
            counts["missing"] += missing
        elif verdict is Seq.DUPLICATE:
            counts["duplicate"] += 1
            self._problem("duplicate sample", f"seq {sample.seq} again")
            return None
        elif verdict is Seq.OUT_OF_ORDER:
            counts["out_of_order"] += 1
            self._problem("out-of-order sample", f"seq {sample.seq} after {self.tracker.last}")
            return None
        elif verdict is Seq.RESTART:
            counts["restarts"] += 1
            est.reset()
            if (
                sample.boot is not None
                and sample.boot != boot_before
                and sample.boot in self._boots_before
            ):
                # a device does not boot back into an earlier run: two publishers share the
                # name, and each of their samples restarts the other's (rate-limited)
                self._problem(
                    "two publishers on one device name?",
                    f"boot id {sample.boot!r} came back after {boot_before!r}: each of their "
                    "samples resets the estimator; give each publisher its own --device",
                )
            else:
                self._problems.warning(
                    f"{self.device}: device restarted",
                    f"seq {sample.seq} after {self.last_seq}: estimator reset",
                )
            if (
                boot_before is not None
                and boot_before != sample.boot
                and boot_before not in self._boots_before
            ):
                self._boots_before.append(boot_before)
        self._state_body = None
        out = est.update(sample.velocity, sample.torque)
        payload = encode_estimate(sample.seq, sample.stamp_ns, out, self.config_rev, est.last_peak)
        if payload is None or not est.state_is_finite():
            counts["diverged"] += 1
            est.reset()
            self._problem(
                "estimator diverged", f"non-finite state at seq {sample.seq}; estimator reset"
            )
            return None
        self.last_seq = sample.seq
        self.last_stamp_ns = sample.stamp_ns
        return payload

    def published(self, latency_ns: int) -> None:
        """Count one published estimate and its processing latency."""
        self.counts["published"] += 1
        self.rate.tick()
        self.latency.add(latency_ns)

    # -- configs --------------------------------------------------------------------------------

    def on_config(self, payload: Any) -> bool:
        """Apply a config payload; False (and ``last_error``) if it is refused.

        A refused config changes nothing: the estimator keeps its last valid parameters.
        Accepted configs increase ``config_rev``, which every later estimate carries.
        """
        try:
            cfg = wire.decode_config(payload)
            self.params = apply_config(self.params, self.estimator, cfg)
        except ValueError as exc:  # WireError, or EstimatorParams naming the field
            self.counts["configs_refused"] += 1
            self.last_error = f"config refused: {exc}"
            self._problems.warning(f"{self.device}: config refused", str(exc))
            return False
        self._state_body = None
        self.config_rev += 1
        self.counts["configs"] += 1
        self._changes.report(
            f"{self.device}: config",
            f"rev {self.config_rev}{' (reset)' if cfg.reset else ''}: "
            + json.dumps(dict(cfg.params), separators=(",", ":")),
        )
        return True

    # -- state and status --------------------------------------------------------------------------

    def state(self) -> dict[str, Any]:
        """The estimator's state after the last estimated sample (the ``estimator/state`` reply).

        ``seq`` and ``stamp_ns`` are those of the last sample the estimator processed; a replay
        that sets this state and feeds the samples after ``seq`` reproduces the estimates.
        """
        est = self.estimator
        out = self._state_head()
        if est is None:
            out.update(weights=None, covariance=None, sigma=None, last_v=None)
        else:
            st = est.get_state()
            out.update(
                weights=st.weights.tolist(),
                covariance=st.covariance.tolist(),
                sigma=st.sigma.tolist(),
                # the velocity the robust variant falls back on for a rejected sample
                last_v=st.last_v.tolist(),
                # the robust variant's band monitor and torque model (estimator.rls)
                band=st.band.tolist(),
                torque=st.torque.tolist(),
            )
        return out

    def _state_head(self) -> dict[str, Any]:
        return {
            "v": wire.WIRE_VERSION,
            "device": self.device,
            "seq": self.last_seq,
            "stamp_ns": self.last_stamp_ns,
            "params": self.params.to_dict(),
            "config_rev": self.config_rev,
            "joints": self.joints,
            "boot": self.tracker.boot,
        }

    def state_payload(self) -> bytes | None:
        """The payload of the state reply: :meth:`state` as compact JSON (floats shortest-exact,
        written by orjson straight from the arrays), or None before the first sample.

        Made once per state: queries between two samples (a flood of them) get the same bytes
        instead of costing a serialisation each (14 ms with json.dumps at 256 joints and order
        8, during which no sample is estimated).

        Raises
        ------
        ValueError
            If a number of the state is not finite (never kept: the estimator is reset).
        """
        est = self.estimator
        if est is None:
            return None
        body = self._state_body
        if body is None:
            st = est.get_state()
            names = ("weights", "covariance", "sigma", "last_v", "band", "torque")
            arrays = tuple(getattr(st, name) for name in names)
            if not all(np.isfinite(a).all() for a in arrays):
                raise ValueError("the estimator's state is not finite")
            out = self._state_head()
            out.update(zip(names, arrays, strict=True))
            body = self._state_body = orjson.dumps(out, option=orjson.OPT_SERIALIZE_NUMPY)
        return body

    def status(self, started: float) -> wire.Status:
        self._problems.flush()
        self._changes.flush()
        return make_status(
            "estimator",
            self.device,
            started,
            self.counts,
            self.rate.rate(),
            latency_ms=self.latency.summary(),
            params=self.params.to_dict(),
            last_error=self.last_error,
            extra={
                "joints": self.joints,
                "config_rev": self.config_rev,
                "seq": self.last_seq,
                "boot": self.tracker.boot,
            },
        )
