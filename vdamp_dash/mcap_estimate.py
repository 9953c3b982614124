"""Estimation from MCAP recordings: the re-estimation core, array loading, ``vdamp estimate REC.mcap``.

:class:`Reestimator` is a sans-IO replica of what ``vdamp estimator``
(:class:`vdamp_dash.estimator_service.DeviceEstimator`) does with the messages of a device: it
decodes samples as the wire does (rejects what the wire rejects), ignores duplicate and late ones
(:class:`vdamp_dash.service.SeqTracker`), resets at a device restart and when the estimator
diverges, starts afresh for another joint count, runs a :class:`estimator.DampingEstimator` and
applies ``vdamp/D/estimator/config`` messages. Fed with a recording, from the estimator state the
recorder took at the start (``vdamp.session`` metadata), it reproduces the recorded estimates.

Configs and the samples they apply to
-------------------------------------
The recorder sees a config message at some point between two samples, but the estimator
applied it at another point (it has its own subscriber and queue, and lags by its queue), even
before samples that were recorded before the config. Each recorded estimate carries the
configuration revision ``config_rev`` it was computed with, so the re-estimator holds every
sample until its recorded estimate has been read (or a config it needs, if that was recorded
later) and applies exactly the configs that estimate says were in force. A sample without an
estimate, when later samples have theirs, was not estimated live (the service's queue was full,
or the wire rejected it) and is left out. Without recorded estimates for the device (or after
:data:`PENDING_LIMIT` samples without one) a config applies where it was recorded.

Speed
-----
Samples are decoded with a typed ``msgspec`` decoder whose constraints are those of
:func:`vdamp_dash.wire.decode_sample` (anything it does not accept goes to the wire's decoder,
which has the last word); with :attr:`Reestimator.lean`, samples whose recorded estimates vouch
for them are decoded only as far as the recursion needs. The recursion runs on blocks
(:meth:`DampingEstimator.run`), estimate payloads are encoded with the fields, order and numbers
of :meth:`vdamp_dash.wire.Estimate.to_json`, and the garbage collector is paused per chunk
(:func:`gc_paused`).
"""

from __future__ import annotations

import argparse
import csv
import gc
import math
import sys
from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from itertools import chain, islice
from typing import Annotated, Any, Literal

import msgspec
import numpy as np
import numpy.typing as npt

from estimator import FIELD_NAMES, DampingEstimator, EstimatorParams
from estimator import Estimate as BlockEstimate
from vdamp_dash import mcap_io, wire
from vdamp_dash.csvlog import number
from vdamp_dash.errors import CliError, os_message, recording_error
from vdamp_dash.estimate_output import (
    SummaryBuilder,
    describe_reproduction,
    estimate_columns,
    format_summary,
)
from vdamp_dash.estimator_flags import explicit_changes, params_from_args
from vdamp_dash.live.service import Seq, SeqTracker

FloatArray = npt.NDArray[np.float64]

#: samples held back waiting for their recorded estimates before they are estimated anyway
PENDING_LIMIT = 10_000
#: samples estimated in one call of the recursion
BLOCK = 4096

# --------------------------------------------------------------------------------------------
# Decoding samples and estimates fast, with the wire's rules (vdamp_dash.wire's fast paths)
# --------------------------------------------------------------------------------------------

_ACCEPTED = (Seq.FIRST, Seq.NEXT, Seq.GAP, Seq.RESTART)

DecodedSample = wire.SampleFields
DecodedEstimate = wire.EstimateFields
decode_sample = wire.read_sample
decode_estimate = wire.read_estimate

_Int = Annotated[int, msgspec.Meta(ge=0, le=wire.INT64_MAX)]
_Motion = Annotated[
    list[Annotated[float, msgspec.Meta(ge=-wire.LIMIT_MOTION, le=wire.LIMIT_MOTION)]],
    msgspec.Meta(min_length=1, max_length=wire.MAX_JOINTS),
]


class _LeanSample(msgspec.Struct):
    """What the recursion needs of a sample (other fields skipped, not checked): for
    samples whose recorded estimate shows the service accepted them."""

    seq: _Int
    stamp_ns: _Int
    velocity: _Motion
    torque: _Motion
    v: Literal[1] = 1
    boot: Any = None


class _SeqRev(msgspec.Struct):
    """The ``seq`` and ``config_rev`` of an estimate (other fields skipped)."""

    seq: int
    config_rev: int


_lean_decoder = msgspec.json.Decoder(_LeanSample)
_seq_rev_decoder = msgspec.json.Decoder(_SeqRev)


# --------------------------------------------------------------------------------------------
# Encoding estimates fast (the bytes of wire.Estimate.to_json)
# --------------------------------------------------------------------------------------------


def _valid_rows(out: BlockEstimate) -> npt.NDArray[np.bool_]:
    """Rows (samples) that make a valid estimate once clipped to the wire's bounds (as the
    service clips): every number finite, the forgetting factor in (0, 1]."""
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
    """The estimate payloads of a block: the bytes the estimator service publishes
    (:func:`wire.estimate_payloads`: the fields, order and numbers of ``wire.Estimate``,
    floats shortest-exact), numbers clipped to ``wire.LIMIT_ESTIMATE`` as the service clips them.

    A row with a non-finite number is ``None``.
    """
    e = wire.LIMIT_ESTIMATE
    ok = _valid_rows(out)

    def bounded(x: np.ndarray, lo: float = -e) -> np.ndarray:
        if x.size and not (x.min() >= lo and x.max() <= e):
            x = np.clip(x, lo, e)  # (NaN stays NaN, and its row is None)
        return x

    payloads: list[bytes | None] = list(
        wire.estimate_payloads(
            seq,
            stamp_ns,
            bounded(out.damping),
            bounded(out.torque_est),
            out.forgetting,
            bounded(out.weights),
            bounded(out.damping_std, 0.0),
            out.updated,
            config_rev,
            bounded(out.error),
        )
    )
    if not ok.all():
        for k in np.flatnonzero(~ok).tolist():
            payloads[k] = None
    return payloads


@contextmanager
def gc_paused() -> Iterator[None]:
    """Pause Python's cyclic garbage collector for a short, allocation-heavy stretch.

    Decoding a chunk allocates tens of thousands of small lists and tuples, which makes the
    collector run over and over (half the time of a re-estimation); nothing of it forms cycles,
    so reference counting frees it all anyway. Only for stretches of milliseconds: the collector
    is process-wide.
    """
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


# --------------------------------------------------------------------------------------------
# The re-estimator
# --------------------------------------------------------------------------------------------


def params_from_dict(
    obj: Mapping[str, Any] | None, base: EstimatorParams | None = None
) -> EstimatorParams:
    """EstimatorParams from a recorded dict (unknown keys ignored); ``base`` for the others."""
    base = base or EstimatorParams()
    if not isinstance(obj, Mapping):
        return base
    known = {k: v for k, v in obj.items() if k in FIELD_NAMES}
    try:
        return base.replace(**known)
    except (ValueError, TypeError):
        return base


def restore_state(est: DampingEstimator, state: Mapping[str, Any]) -> bool:
    """Put a recorded estimator state (weights, covariance, sigma, last_v) into ``est``.

    Returns False (and leaves ``est`` as it is) if the state does not fit its shape.
    """
    try:
        est.set_state(
            weights=state["weights"],
            covariance=state["covariance"],
            sigma=np.reshape(state["sigma"], -1),
            last_v=np.reshape(state.get("last_v", np.zeros(est.joints)), -1),
        )
    except (KeyError, TypeError, ValueError):
        return False
    return True


@dataclass
class Reestimates:
    """Re-estimates of a block of one device's samples, all with the same configuration.

    Indices count every message fed to the :class:`Reestimator` since it was made (or since
    :attr:`Reestimator.fed` was set): ``index[k]`` is that of sample ``k``, ``at[k]`` that of the
    message after which its estimate became known (its own sample, or a later message when it
    waited for a pending config).
    """

    device: str
    index: list[int]
    at: list[int]
    log_time: list[int]
    seq: list[int]
    stamp_ns: list[int]
    velocity: FloatArray  # (T, J)
    torque: FloatArray  # (T, J)
    out: BlockEstimate  # (T, J) arrays, weights (T, J, n)
    config_rev: int
    samples: list[DecodedSample] = field(default_factory=list, repr=False)

    def __len__(self) -> int:
        return len(self.seq)

    def payloads(self) -> list[bytes | None]:
        """The estimate payloads (see :func:`encode_estimates`)."""
        return encode_estimates(self.seq, self.stamp_ns, self.out, self.config_rev)


@dataclass
class _Device:
    params: EstimatorParams
    snapshot: Mapping[str, Any] | None = None
    est: DampingEstimator | None = None
    tracker: SeqTracker = field(default_factory=SeqTracker)
    queue: list[tuple[int, int, DecodedSample, int, bool]] = field(default_factory=list)
    configs: deque = field(default_factory=deque)  # (index, config) of recorded configs
    revs: deque = field(default_factory=deque)  # (seq, config_rev, index) of recorded estimates
    follow_revs: bool = True
    started: bool = False
    joints: int | None = None  # of the last accepted sample
    _rev: int | None = None
    rev_tag: bytes = b""

    @property
    def rev(self) -> int | None:
        return self._rev

    @rev.setter
    def rev(self, value: int | None) -> None:
        self._rev = value
        self.rev_tag = b"" if value is None else b'"config_rev":%d' % value


class Reestimator:
    """Re-run the estimator service on recorded messages (module docstring).

    Parameters
    ----------
    params : EstimatorParams, optional
        The parameters of every device without a state snapshot (default ``EstimatorParams()``).
    states : mapping of str to dict, optional
        Per device, the estimator state recorded at the start (``seq``, ``params``,
        ``config_rev``, ``weights``, ``covariance``, ``sigma``, ``last_v``): samples up to
        ``seq`` are skipped (the estimator had them) and the recursion continues from it.
    follow_configs : bool
        Apply recorded config messages (True reproduces the session; False keeps ``params``).
    estimate_devices : iterable of str, optional
        Devices whose estimates were recorded (their ``config_rev`` places the configs); None:
        assume every device's were.
    devices : iterable of str, optional
        Only these devices.

    Attributes
    ----------
    rejected, ignored : int
        Samples the wire rejects, and duplicate or late samples.
    warnings : list of str
        Things that make an exact reproduction impossible (e.g. a config that was not recorded).
    """

    def __init__(
        self,
        params: EstimatorParams | None = None,
        states: Mapping[str, Mapping[str, Any]] | None = None,
        *,
        follow_configs: bool = True,
        estimate_devices: Iterable[str] | None = None,
        devices: Iterable[str] | None = None,
    ) -> None:
        self.params = params or EstimatorParams()
        self.states = dict(states or {})
        self.follow_configs = follow_configs
        self.estimate_devices = None if estimate_devices is None else set(estimate_devices)
        #: decode only seq, stamp, velocity and torque of samples whose estimates were recorded
        #: (their estimate shows the service accepted them); the samples in :class:`Reestimates`
        #: then lack the other fields
        self.lean = False
        self.devices = None if devices is None else set(devices)
        self._dev: dict[str, _Device] = {}
        self._kinds: dict[str, tuple[str | None, str | None]] = {}
        self.rejected = 0
        self.ignored = 0
        self.skipped = 0
        self.diverged = 0
        self.samples = 0
        self.warnings: list[str] = []
        #: messages fed so far (the base of the indices in :class:`Reestimates`)
        self.fed = 0

    @classmethod
    def for_recording(
        cls,
        rec: mcap_io.Recording,
        params: EstimatorParams | None = None,
        *,
        reproduce: bool = True,
        devices: Iterable[str] | None = None,
        recorded: Mapping[str, EstimatorParams] | None = None,
    ) -> Reestimator:
        """A re-estimator for ``rec``: with ``reproduce``, the recorded state, parameters and
        configs; else ``params`` from a fresh state with the configs ignored.

        ``recorded`` is :func:`recorded_params` of ``rec`` if the caller has it already.
        """
        if not reproduce:
            return cls(params, None, follow_configs=False, devices=devices)
        states = rec.session.get("estimator_state") or {}
        recorded = dict(recorded) if recorded is not None else recorded_params(rec)
        est_devices = {d for d in rec.devices if rec.counts.get(wire.estimate_key(d))}
        r = cls(params, states, follow_configs=True, estimate_devices=est_devices, devices=devices)
        r._recorded_params = recorded
        return r

    _recorded_params: dict[str, EstimatorParams] = {}

    # -- state ---------------------------------------------------------------------------------
    def _device(self, device: str) -> _Device:
        st = self._dev.get(device)
        if st is None:
            snap = self.states.get(device)
            base = self._recorded_params.get(device, self.params)
            if isinstance(snap, Mapping):
                has_state = snap.get("weights") is not None
                st = _Device(
                    params_from_dict(snap.get("params"), base), snapshot=snap if has_state else None
                )
                rev = snap.get("config_rev")
                st.rev = rev if isinstance(rev, int) and not isinstance(rev, bool) else None
                seq = snap.get("seq")
                if isinstance(seq, int) and not isinstance(seq, bool) and seq >= 0:
                    st.tracker.last = seq
                    boot = snap.get("boot")
                    st.tracker.boot = boot if isinstance(boot, str) else None
                    joints = snap.get("joints")
                    if isinstance(joints, int) and not isinstance(joints, bool):
                        st.joints = joints
                    elif has_state:
                        st.joints = len(snap["weights"])
            else:
                st = _Device(base)
            # Only a reproduction waits for the recorded estimates (whose config_rev places the
            # configs); a what-if run with configs ignored estimates each sample as it comes.
            st.follow_revs = self.follow_configs and (
                self.estimate_devices is None or device in self.estimate_devices
            )
            self._dev[device] = st
        return st

    def estimator(self, device: str) -> DampingEstimator | None:
        """The estimator of ``device`` (None before its first sample)."""
        st = self._dev.get(device)
        return None if st is None else st.est

    def config_rev(self, device: str) -> int | None:
        st = self._dev.get(device)
        return None if st is None else st.rev

    def checkpoint(self) -> dict[str, Any]:
        """A copy of the whole state (for seeking in a replay); see :meth:`restore`."""
        snap: dict[str, Any] = {}
        for device, st in self._dev.items():
            est = st.est
            snap[device] = {
                "params": st.params,
                "rev": st.rev,
                "tracker": (st.tracker.last, st.tracker.boot),
                "queue": list(st.queue),
                "configs": list(st.configs),
                "revs": list(st.revs),
                "follow_revs": st.follow_revs,
                "snapshot": st.snapshot,
                "started": st.started,
                "joints": st.joints,
                "est": None
                if est is None
                else (
                    est.joints,
                    est.params,
                    est.weights,
                    est.covariance,
                    est.sigma,
                    est.get_state().last_v,
                ),
            }
        counts = (self.rejected, self.ignored, self.skipped, self.diverged, self.samples, self.fed)
        return {"devices": snap, "counts": counts, "warnings": list(self.warnings)}

    def restore(self, cp: Mapping[str, Any]) -> None:
        """Back to a :meth:`checkpoint`."""
        self._dev = {}
        for device, d in cp["devices"].items():
            st = _Device(d["params"], snapshot=d["snapshot"], follow_revs=d["follow_revs"])
            st.rev = d["rev"]
            st.started = d["started"]
            st.joints = d["joints"]
            st.tracker.last, st.tracker.boot = d["tracker"]
            st.queue = list(d["queue"])
            st.configs = deque(d["configs"])
            st.revs = deque(d["revs"])
            if d["est"] is not None:
                joints, params, w, P, sigma, last_v = d["est"]
                st.est = DampingEstimator(params, joints)
                restore_state(
                    st.est, {"weights": w, "covariance": P, "sigma": sigma, "last_v": last_v}
                )
            self._dev[device] = st
        self.rejected, self.ignored, self.skipped, self.diverged, self.samples, self.fed = cp[
            "counts"
        ]
        self.warnings = list(cp["warnings"])

    # -- feeding ---------------------------------------------------------------------------------
    def _kind(self, topic: str) -> tuple[str | None, str | None]:
        dk = self._kinds.get(topic)
        if dk is None:
            try:
                dk = wire.parse_key(topic)
            except wire.WireError:
                dk = (None, None)
            if dk[0] is not None and self.devices is not None and dk[0] not in self.devices:
                dk = (None, None)
            self._kinds[topic] = dk
        return dk

    def feed(self, messages: Sequence[mcap_io.RecordedMessage]) -> list[Reestimates]:
        """Process recorded messages in order; returns the re-estimates that became known.

        Until the drain at the end, a device's samples only queue up (``queue``), and in a
        reproduction its estimates and configs too (``revs``, ``configs``): so they are gathered
        per device and kind and taken in batches, which leaves the same state as taking them one
        by one in message order, at a fraction of the calls (only the order of :attr:`warnings`
        within a chunk may differ: they come device by device). The one exception is a config
        of a device without recorded estimates: it runs the samples queued before it, so that
        device's samples gathered so far are taken first.
        """
        blocks: list[Reestimates] = []
        base = self.fed
        kinds = self._kinds
        follow = self.follow_configs
        devs = self._dev
        samples: dict[str, tuple[list[int], list[mcap_io.RecordedMessage]]] = {}
        estimates: dict[str, tuple[list[int], list[bytes]]] = {}
        for i, m in enumerate(messages, base):
            dk = kinds.get(m[0])
            if dk is None:
                dk = self._kind(m[0])
            device, kind = dk
            if kind == "sample":
                g = samples.get(device)
                if g is None:
                    if device not in devs:
                        self._device(device)  # devices are made in the order they appear
                    g = samples[device] = ([], [])
                g[0].append(i)
                g[1].append(m)
            elif kind == "estimate":
                if follow:
                    e = estimates.get(device)
                    if e is None:
                        # An estimate can be recorded before its sample (an estimator that is
                        # the router runs its own subscriber before forwarding the sample), so
                        # the device may start at its first estimate.
                        st = devs.get(device) or self._device(device)
                        if not st.follow_revs:
                            continue
                        e = estimates[device] = ([], [])
                    e[0].append(i)
                    e[1].append(m[3])
            elif kind == "config" and follow:
                st = devs.get(device)
                if st is not None and not st.follow_revs and device in samples:
                    self._take_samples(st, device, *samples.pop(device))
                self._on_config(device, i, m[3], blocks)
        for device, (index, msgs) in samples.items():
            self._take_samples(devs[device], device, index, msgs)
        for device, (index, datas) in estimates.items():
            self._take_estimates(devs[device], index, datas)
        self.fed = base + len(messages)
        for device, st in self._dev.items():
            if st.queue:
                self._drain(st, device, blocks)
        return blocks

    def _take_samples(
        self, st: _Device, device: str, index: list[int], msgs: list[mcap_io.RecordedMessage]
    ) -> None:
        """Queue a device's samples (``index``: their message indices): in one go when each
        decodes and they simply continue the sequence (the common case), else one by one
        (:meth:`_on_sample`, which also counts the rejected and ignored ones)."""
        dec = _lean_decoder.decode if self.lean and st.follow_revs else decode_sample
        try:
            decoded = [dec(m[3]) for m in msgs]
        except (msgspec.ValidationError, msgspec.DecodeError, wire.WireError):
            pass
        else:
            if self._continues(st, decoded):
                log_times = [m[1] for m in msgs]
                no = [False] * len(index)
                st.queue.extend(zip(index, log_times, decoded, index, no, strict=True))
                return
        for i, m in zip(index, msgs, strict=True):
            self._on_sample(device, i, m[1], m[3])

    def _continues(self, st: _Device, decoded: list[Any]) -> bool:
        """Whether decoded samples (lean or in full) are each the next of the sequence, with the
        device's joint count and boot id; if so they are taken (what :meth:`_on_sample` does
        with each such sample, done for all at once)."""
        tr, joints, n = st.tracker, st.joints, len(decoded)
        last = tr.last
        if last is None or joints is None or not n:
            return False
        if [s.seq for s in decoded] != list(range(last + 1, last + 1 + n)):
            return False
        boots = [s.boot for s in decoded]
        b0 = boots[0]
        if boots.count(b0) != n or (
            b0 is not None and (type(b0) is not str or tr.boot not in (None, b0))
        ):
            return False
        if not all(len(s.velocity) == joints == len(s.torque) for s in decoded):
            return False
        tr.last = last + n
        if b0 is not None:
            tr.boot = b0
        st.started = True
        self.samples += n
        return True

    def _take_estimates(self, st: _Device, index: list[int], datas: list[bytes]) -> None:
        """Note the ``seq`` and ``config_rev`` of a device's recorded estimates."""
        dec = _seq_rev_decoder.decode
        try:
            es = [dec(d) for d in datas]
        except (msgspec.ValidationError, msgspec.DecodeError):
            for i, d in zip(index, datas, strict=True):
                self._on_estimate(st, i, d)
        else:
            revs = zip([e.seq for e in es], [e.config_rev for e in es], index, strict=True)
            st.revs.extend(revs)
        if not st.started:  # before the device's first sample only the last few can be its own
            while len(st.revs) > PENDING_LIMIT:
                st.revs.popleft()

    def finish(self) -> list[Reestimates]:
        """Estimate the samples still held back (the end of the recording)."""
        blocks: list[Reestimates] = []
        for device, st in self._dev.items():
            if st.queue:
                self._drain(st, device, blocks, force=True)
        return blocks

    def _on_sample(self, device: str, i: int, log_time: int, data: bytes) -> None:
        st = self._dev.get(device) or self._device(device)
        s = None
        if self.lean and st.follow_revs:
            # its recorded estimate (or the lack of one) will tell whether the service took it
            try:
                s = _lean_decoder.decode(data)
                if len(s.velocity) != len(s.torque):
                    s = None
                else:
                    b = s.boot
                    s.boot = b if type(b) is str else str(b) if type(b) is int else None
            except (msgspec.ValidationError, msgspec.DecodeError):
                s = None
        if s is None:
            try:
                s = decode_sample(data)
            except wire.WireError:
                self.rejected += 1
                return
        joints = len(s.velocity)
        fresh = st.joints is not None and joints != st.joints
        if fresh:  # as the service: another joint count is a fresh estimator and sequence
            st.tracker.reset()
        st.joints = joints
        tr, seq, boot = st.tracker, s.seq, s.boot
        last = tr.last
        if last is not None and seq == last + 1 and (boot is None or tr.boot in (None, boot)):
            tr.last = seq  # Seq.NEXT, the common case, without the call
            if boot is not None:
                tr.boot = boot
            restart = False
        else:
            verdict, _ = tr.check(seq, boot)
            if verdict not in _ACCEPTED:
                self.ignored += 1
                return
            restart = verdict is Seq.RESTART
            if st.snapshot is not None and not st.started:
                seq0 = st.snapshot.get("seq")
                if isinstance(seq0, int) and seq > seq0 + 1 and not restart:
                    self._warn(
                        f"{device}: samples {seq0 + 1} to {seq - 1}, after the estimator state "
                        "recorded at the start, are not in the recording; the re-estimate may "
                        "differ"
                    )
        st.started = True
        self.samples += 1
        st.queue.append((i, log_time, s, i, restart and not fresh))

    def _on_config(self, device: str, i: int, data: bytes, blocks: list[Reestimates]) -> None:
        try:
            cfg = wire.decode_config(data)
        except wire.WireError:
            return  # the estimator rejects it too: no new revision
        st = self._device(device)
        if st.follow_revs:
            st.configs.append((i, cfg))  # applied where the recorded estimates say
            return
        if st.queue:  # no recorded estimates: it applies where it was recorded
            self._run(st, device, st.queue, blocks)
            st.queue = []
        self._apply(st, cfg)

    def _on_estimate(self, st: _Device, i: int, data: bytes) -> None:
        rev = seq = None
        try:
            e = _seq_rev_decoder.decode(data)
            rev, seq = e.config_rev, e.seq
        except (msgspec.ValidationError, msgspec.DecodeError):
            pass
        if rev is None or seq is None:
            try:
                e = decode_estimate(data)
            except wire.WireError:
                return
            rev, seq = e.config_rev, e.seq
        st.revs.append((seq, rev, i))

    def _drain(
        self, st: _Device, device: str, blocks: list[Reestimates], force: bool = False
    ) -> None:
        """Estimate the held samples whose configuration is known.

        Without recorded estimates a sample's configuration is the current one. With them, a
        sample waits for its estimate: the configs up to that estimate's ``config_rev`` are
        applied first (waiting for a config recorded after the estimate, too). ``force`` (the
        end, or too long a wait) estimates the rest with the configuration as it is.
        """
        q = st.queue
        if not st.follow_revs:
            self._run(st, device, q, blocks)
            st.queue = []
            return
        if not force and len(q) > PENDING_LIMIT:
            self._warn(
                f"{device}: no recorded estimate for {len(q)} samples; estimating them with the "
                "configuration as recorded"
            )
            force = True
        revs = st.revs
        last = self.fed - 1
        run: list[tuple[int, int, DecodedSample, int, bool]] = []
        k, n = 0, len(q)
        rev0 = st.rev
        if rev0 is not None and revs:
            # the common case, cheaply: each sample followed by its estimate, same revision
            m = min(n, len(revs))
            head = list(islice(revs, m))
            if [it[2].seq for it in q[:m]] == [r[0] for r in head] and [r[1] for r in head].count(
                rev0
            ) == m:
                k = m
            else:
                for item, r in zip(q, head):  # noqa: B905 - the shorter one bounds the prefix
                    if item[2].seq != r[0] or r[1] != rev0:
                        break
                    k += 1
            if k:
                run = [
                    (it[0], it[1], it[2], max(it[0], r[2]), it[4])
                    for it, r in zip(q[:k], head[:k], strict=True)
                ]
                if k == len(revs):
                    revs.clear()
                else:
                    for _ in range(k):
                        revs.popleft()
        while k < n:
            item = q[k]
            seq = item[2].seq
            while revs and revs[0][0] < seq:
                revs.popleft()  # estimates of samples not recorded (or before the snapshot)
            if revs and revs[0][0] == seq:
                _, rev, at = revs[0]
                if st.rev is None:
                    # the configs recorded before this estimate were applied before it (not
                    # those after it in the same chunk)
                    st.rev = max(0, rev - sum(1 for idx, _ in st.configs if idx < at))
                need = rev - st.rev
                if need > 0:
                    if len(st.configs) < need and not force:
                        break  # its config is not recorded yet: wait for it
                    if run:
                        self._run(st, device, run, blocks)
                        run = []
                    while st.configs and st.rev < rev:
                        self._apply(st, st.configs.popleft()[1])
                    if st.rev < rev:
                        self._warn(
                            f"{device}: config_rev {rev} at seq {seq} but only {st.rev} "
                            "configs were recorded; the re-estimate may differ from there"
                        )
                        st.rev = rev
                elif need < 0:
                    self._warn(
                        f"{device}: config_rev went back from {st.rev} to {rev} at seq {seq} "
                        "(the estimator restarted?); the re-estimate may differ from there"
                    )
                    st.rev = rev
                revs.popleft()
                run.append((item[0], item[1], item[2], max(item[0], at), item[4]))
            elif revs:
                # a later sample's estimate is recorded but not this one's: the estimator did
                # not estimate it (its queue was full); leave it out as it did
                self.skipped += 1
            elif force:
                run.append((item[0], item[1], item[2], max(item[0], last), item[4]))
            else:
                break  # its estimate is not recorded yet: wait for it
            k += 1
        if run:
            self._run(st, device, run, blocks)
        if force:
            while st.configs:
                self._apply(st, st.configs.popleft()[1])
        st.queue = q[k:]

    def _apply(self, st: _Device, cfg: wire.Config) -> None:
        params = dict(cfg.params)
        try:
            if st.est is not None:
                st.est.set_params(**params)
                if cfg.reset:
                    st.est.reset()
                st.params = st.est.params
            else:
                st.params = st.params.replace(**params)
                st.snapshot = None if cfg.reset else st.snapshot
        except ValueError as exc:
            self._warn(f"config {dict(params)} not applied: {exc}")
            return
        st.rev = (st.rev or 0) + 1

    def _warn(self, text: str) -> None:
        if text not in self.warnings and len(self.warnings) < 100:
            self.warnings.append(text)

    def _run(
        self,
        st: _Device,
        device: str,
        items: Sequence[tuple[int, int, DecodedSample, int, bool]],
        blocks: list[Reestimates],
    ) -> None:
        """Estimate ``items`` (index, log_time, sample, index of the message it is known at,
        device restart before it) with the current configuration, as the service does: a fresh
        estimator for another joint count, a reset at a device restart, and a reset (and no
        estimate) when the estimator diverges."""
        start = 0
        n = len(items)
        lengths = [len(x[2].velocity) for x in items]
        restarts = [x[4] for x in items]
        while start < n:
            joints = lengths[start]
            stop = start + 1
            while stop < n and lengths[stop] == joints and not restarts[stop]:
                stop += 1
            part = items[start:stop]
            est = st.est
            if est is None or est.joints != joints:
                est = st.est = DampingEstimator(st.params, joints)
                if st.snapshot is not None:
                    if not restore_state(est, st.snapshot):
                        self._warn(f"{device}: the recorded estimator state does not fit; reset")
                    st.snapshot = None
            elif part[0][4]:
                est.reset()  # the device restarted
            samples = [x[2] for x in part]
            vel, tau = _motion(samples, joints)
            before = est.get_state()
            out = est.run(vel, tau)
            if not _all_finite(out, est):
                est.set_state(before)
                part, out = self._run_each(est, part, vel, tau)
                if not part:
                    start = stop
                    continue
                samples = [x[2] for x in part]
                vel, tau = _motion(samples, joints)
            blocks.append(
                Reestimates(
                    device,
                    [x[0] for x in part],
                    [x[3] for x in part],
                    [x[1] for x in part],
                    [s.seq for s in samples],
                    [s.stamp_ns for s in samples],
                    vel,
                    tau,
                    out,
                    st.rev or 0,
                    samples,
                )
            )
            start = stop

    def _run_each(self, est: DampingEstimator, part, vel, tau):
        """Sample by sample, resetting where the estimator diverges (no estimate there)."""
        kept, outs = [], []
        for k, item in enumerate(part):
            o = est.update(vel[k], tau[k])
            if _all_finite(o, est):
                kept.append(item)
                outs.append(o)
            else:
                est.reset()
                self.diverged += 1
        if not kept:
            return [], None
        out = BlockEstimate(
            *(np.stack([getattr(o, f.name) for o in outs]) for f in fields(BlockEstimate))
        )
        return kept, out


def _motion(samples: Sequence[Any], joints: int) -> tuple[FloatArray, FloatArray]:
    """The velocities and torques of samples with ``joints`` joints each, as (T, J) arrays
    (through one flat iterator each: half the time of ``np.array`` of the lists)."""
    n = len(samples) * joints
    vel = np.fromiter(chain.from_iterable([s.velocity for s in samples]), np.float64, n)
    tau = np.fromiter(chain.from_iterable([s.torque for s in samples]), np.float64, n)
    return vel.reshape(-1, joints), tau.reshape(-1, joints)


def _all_finite(out: BlockEstimate, est: DampingEstimator) -> bool:
    """As the service checks: every output and the covariance finite."""
    return bool(
        np.isfinite(out.damping).all()
        and np.isfinite(out.torque_est).all()
        and np.isfinite(out.forgetting).all()
        and np.isfinite(out.damping_std).all()
        and np.isfinite(out.error).all()
        and np.isfinite(out.weights).all()
        and np.isfinite(est.covariance).all()
    )


def recorded_params(rec: mcap_io.Recording) -> dict[str, EstimatorParams]:
    """Per device, the estimator parameters the recording says were in use at its start.

    From the state snapshot (``vdamp.session``), else from the first estimator status (in the
    first 10 s of the recording) that names them.
    """
    out: dict[str, EstimatorParams] = {}
    for device, state in (rec.session.get("estimator_state") or {}).items():
        if isinstance(state, Mapping) and isinstance(state.get("params"), Mapping):
            out[device] = params_from_dict(state["params"])
    for device, params in (rec.session.get("estimator_params") or {}).items():
        if device not in out and isinstance(params, Mapping):
            out[device] = params_from_dict(params)
    missing = [d for d in rec.devices if d not in out and rec.counts.get(wire.status_key(d))]
    first_seconds = rec.start_ns + 10_000_000_000  # statuses come once a second: look at 10 s
    for device in missing:
        for m in rec.messages([wire.status_key(device)], end_ns=first_seconds):
            try:
                status = wire.decode_status(m.data)
            except wire.WireError:
                continue
            if status.service == "estimator" and status.params:
                out[device] = params_from_dict(status.params)
                break
    return out


# --------------------------------------------------------------------------------------------
# Arrays of a device's samples and estimates
# --------------------------------------------------------------------------------------------


@dataclass
class Rejections:
    """The messages of a topic that could not be read, and why.

    ``not_json`` payloads are not JSON at all (another message encoding, such as protobuf or
    cbor); ``invalid`` ones are JSON the wire rejects (``first`` is the wire's reason for the
    first of them); ``other_joints`` have another joint count than the first valid one.
    """

    what: str = "sample"
    encoding: str = "json"
    total: int = 0
    not_json: int = 0
    invalid: int = 0
    first: str = ""
    other_joints: int = 0
    joints: int = 0

    @property
    def count(self) -> int:
        return self.not_json + self.invalid + self.other_joints

    def add(self, exc: wire.WireError) -> None:
        """Count a message the wire's decoder rejected with ``exc``."""
        text = str(exc)
        if text.startswith(("payload: not JSON", "payload: not UTF-8")):
            self.not_json += 1
        else:
            self.invalid += 1
            self.first = self.first or text

    def reasons(self) -> str:
        """Why, e.g. ``3000 are not JSON (message encoding protobuf)`` or ``position: required
        field of a sample is missing (first of 3000)``."""
        parts = []
        if self.not_json:
            parts.append(f"{self.not_json:,} are not JSON (message encoding {self.encoding})")
        if self.invalid:
            parts.append(
                self.first if self.invalid == 1 else f"{self.first} (first of {self.invalid:,})"
            )
        if self.other_joints:
            parts.append(
                f"{self.other_joints:,} have another joint count than the first ({self.joints})"
            )
        return "; ".join(parts)

    def describe(self, device: str) -> str:
        """One sentence: ``x: none of its 3000 samples could be read: ...`` (or ``12 of its``)."""
        if not self.total:
            return f"{device}: no {self.what}s"
        if self.count >= self.total:
            head = f"none of its {self.total:,} {self.what}s could be read"
        else:
            head = f"{self.count:,} of its {self.total:,} {self.what}s could not be read"
        return f"{device}: {head}: {self.reasons()}"


def encoding_of(rec: mcap_io.Recording, topic: str) -> str:
    """The message encoding of ``topic``'s channel(s) (``json`` for vdamp's own files)."""
    found = sorted({ch.message_encoding for ch in rec.channels.values() if ch.topic == topic})
    return ", ".join(e or "none" for e in found) or "unknown"


@dataclass
class SampleArrays:
    """A device's recorded samples: ``t`` in s from the recording's start, the rest (T, J)."""

    t: FloatArray
    seq: npt.NDArray[np.int64]
    stamp_ns: npt.NDArray[np.int64]
    position: FloatArray
    velocity: FloatArray
    torque: FloatArray
    optional: dict[str, np.ndarray]  # normal_force, damping_ref, true_*, saturated (if recorded)
    rejected: int = 0
    why: Rejections = field(default_factory=Rejections)  # what was rejected, and why

    @property
    def joints(self) -> int:
        return self.velocity.shape[1] if self.velocity.ndim == 2 else 0

    def get(self, name: str) -> np.ndarray | None:
        if name in ("position", "velocity", "torque"):
            return getattr(self, name)
        return self.optional.get(name)


@dataclass
class EstimateArrays:
    """A device's estimates (recorded or re-estimated): ``t`` in s, the rest (T, J)."""

    t: FloatArray
    seq: npt.NDArray[np.int64]
    stamp_ns: npt.NDArray[np.int64]
    damping: FloatArray
    torque_est: FloatArray
    forgetting: FloatArray
    weights: FloatArray  # (T, J, n)
    damping_std: FloatArray
    updated: npt.NDArray[np.bool_]
    config_rev: npt.NDArray[np.int64]
    error: FloatArray | None = None
    rejected: int = 0


def _progress(total: int, what: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(
        total=total,
        unit="msg",
        desc=what,
        disable=not enabled,
        file=sys.stderr,
        mininterval=0.5,
        delay=1.0,
        leave=False,
    )


def load_samples(
    rec: mcap_io.Recording,
    device: str,
    *,
    t0_ns: int | None = None,
    progress: bool = False,
    start_ns: int | None = None,
    end_ns: int | None = None,
) -> SampleArrays:
    """Every valid sample of ``device``, in recorded order (``t`` from the receive time); with
    ``start_ns``/``end_ns``, those received in ``[start_ns, end_ns)`` only (absolute ns), so that
    the joint count is that of the first sample in the window."""
    topic = wire.sample_key(device)
    t0 = rec.start_ns if t0_ns is None else t0_ns
    t, samples = [], []
    why = Rejections("sample", encoding_of(rec, topic))
    joints = None
    with _progress(rec.counts.get(topic, 0), f"samples {device}", progress) as bar:
        for m in rec.messages([topic], start_ns, end_ns):
            bar.update()
            why.total += 1
            try:
                s = decode_sample(m.data)
            except wire.WireError as exc:
                why.add(exc)
                continue
            if joints is None:
                joints = why.joints = s.joints
            if s.joints != joints:
                why.other_joints += 1
                continue
            t.append((m.log_time - t0) / 1e9)
            samples.append(s)
    J = joints or 0

    def stack(name: str, dtype=np.float64) -> np.ndarray:
        return np.array([getattr(s, name) for s in samples], dtype=dtype).reshape(len(samples), J)

    optional = {}
    for name in ("normal_force", "damping_ref", "true_velocity", "true_torque", "true_damping"):
        if samples and all(getattr(s, name) is not None for s in samples):
            optional[name] = stack(name)
    if samples and all(s.saturated is not None for s in samples):
        optional["saturated"] = stack("saturated", np.bool_)
    return SampleArrays(
        np.array(t, dtype=np.float64),
        np.array([s.seq for s in samples], dtype=np.int64),
        np.array([s.stamp_ns for s in samples], dtype=np.int64),
        stack("position"),
        stack("velocity"),
        stack("torque"),
        optional,
        why.count,
        why,
    )


def load_estimates(
    rec: mcap_io.Recording, device: str, *, t0_ns: int | None = None, progress: bool = False
) -> EstimateArrays | None:
    """Every valid recorded estimate of ``device`` (None if there are none)."""
    topic = wire.estimate_key(device)
    if not rec.counts.get(topic):
        return None
    t0 = rec.start_ns if t0_ns is None else t0_ns
    t, ests, rejected = [], [], 0
    shape = None
    with _progress(rec.counts.get(topic, 0), f"estimates {device}", progress) as bar:
        for m in rec.messages([topic]):
            bar.update()
            try:
                e = decode_estimate(m.data)
            except wire.WireError:
                rejected += 1
                continue
            joints = len(e.damping)
            shape = shape or joints
            if joints != shape:  # another joint count: not the same device any more
                rejected += 1
                continue
            t.append((m.log_time - t0) / 1e9)
            ests.append(e)
    if not ests:
        return None
    J = shape
    n = max(len(e.weights[0]) for e in ests)  # an order change pads the weights with NaN

    def stack(name: str, dtype=np.float64) -> np.ndarray:
        return np.array([getattr(e, name) for e in ests], dtype=dtype).reshape(len(ests), J)

    error = stack("error") if all(e.error is not None for e in ests) else None
    return EstimateArrays(
        np.array(t, dtype=np.float64),
        np.array([e.seq for e in ests], dtype=np.int64),
        np.array([e.stamp_ns for e in ests], dtype=np.int64),
        stack("damping"),
        stack("torque_est"),
        stack("forgetting"),
        np.array(
            [[list(row) + [math.nan] * (n - len(row)) for row in e.weights] for e in ests],
            dtype=np.float64,
        ).reshape(len(ests), J, n),
        stack("damping_std"),
        stack("updated", np.bool_),
        np.array([e.config_rev for e in ests], dtype=np.int64),
        error,
        rejected,
    )


def reestimate(
    rec: mcap_io.Recording,
    params: EstimatorParams | None = None,
    *,
    reproduce: bool = True,
    devices: Iterable[str] | None = None,
    progress: bool = False,
) -> tuple[dict[str, EstimateArrays], Reestimator]:
    """Re-estimate a whole recording; per device, the estimates as arrays (``t`` from the
    receive time of each sample), and the :class:`Reestimator` (for its counts and warnings)."""
    r = Reestimator.for_recording(rec, params, reproduce=reproduce, devices=devices)
    r.lean = reproduce  # only the estimates are returned: samples need not be decoded in full
    topics = None
    if devices is not None:
        topics = [wire.key(kind, d) for d in devices for kind in ("sample", "estimate", "config")]
    per: dict[str, list[Reestimates]] = {}
    with _progress(rec.message_count, "re-estimating", progress) as bar:
        for chunk, data in rec.chunks_ahead(rec.readable_chunks()):
            with gc_paused():
                msgs = rec.chunk_messages(chunk, data)
                if topics is not None:
                    msgs = [m for m in msgs if m.topic in topics]
                for b in r.feed(msgs):
                    b.samples = []  # not returned: the collector need not walk them at every pass
                    per.setdefault(b.device, []).append(b)
            bar.update(len(msgs))
        for b in r.finish():
            b.samples = []
            per.setdefault(b.device, []).append(b)
    return {d: _stack_reestimates(blocks, rec.start_ns) for d, blocks in per.items()}, r


def _stack_reestimates(blocks: list[Reestimates], t0: int) -> EstimateArrays:
    """One device's blocks as arrays (blocks of another joint count than the first are left
    out; a change of order pads the weights with NaN)."""
    J = blocks[0].out.damping.shape[1]
    blocks = [b for b in blocks if b.out.damping.shape[1] == J]
    n = max(b.out.weights.shape[-1] for b in blocks)

    def cat(name: str) -> np.ndarray:
        return np.concatenate([getattr(b.out, name) for b in blocks])

    weights = np.concatenate(
        [
            np.pad(
                b.out.weights,
                ((0, 0), (0, 0), (0, n - b.out.weights.shape[-1])),
                constant_values=np.nan,
            )
            for b in blocks
        ]
    )
    times = np.concatenate([np.array(b.log_time, dtype=np.int64) for b in blocks])
    return EstimateArrays(
        (times - t0) / 1e9,
        np.concatenate([np.array(b.seq, dtype=np.int64) for b in blocks]),
        np.concatenate([np.array(b.stamp_ns, dtype=np.int64) for b in blocks]),
        cat("damping"),
        cat("torque_est"),
        cat("forgetting"),
        weights,
        cat("damping_std"),
        cat("updated"),
        np.concatenate([np.full(len(b), b.config_rev, dtype=np.int64) for b in blocks]),
        cat("error"),
    )


# --------------------------------------------------------------------------------------------
# vdamp estimate REC.mcap -o OUT.csv
# --------------------------------------------------------------------------------------------

_OPTIONAL_COLUMNS = ("normal_force", "damping_ref", "true_damping")


def pick_device(rec: mcap_io.Recording, device: str | None) -> str:
    """``device`` if the recording has its samples, else the only device with samples."""
    with_samples = [d for d in rec.devices if rec.counts.get(wire.sample_key(d))]
    if device is not None:
        if device not in with_samples:
            raise CliError(
                f"--device {device}: no samples of it in {rec.name} "
                f"(devices with samples: {', '.join(with_samples) or 'none'})"
            )
        return device
    if not with_samples:
        raise CliError(f"{rec.name}: the recording holds no samples")
    if len(with_samples) > 1:
        raise CliError(
            f"{rec.name} has samples of {len(with_samples)} devices "
            f"({', '.join(with_samples)}); choose one with --device"
        )
    return with_samples[0]


def run(args: argparse.Namespace, params: EstimatorParams) -> int:
    """``vdamp estimate REC.mcap -o OUT.csv``: re-estimate a recording into a CSV file.

    With no estimator flag the recording is re-estimated as it was estimated live (recorded
    parameters, state and configs); estimator flags start from a fresh state with the recorded
    parameters overridden by the flags and the recorded configs ignored.
    """
    progress = not getattr(args, "no_progress", False)
    try:
        rec = mcap_io.open_recording(args.input)
    except mcap_io.RecordingError as exc:
        raise recording_error(
            exc, "vdamp estimate reads a file as a CSV log when its name does not end in .mcap"
        ) from None
    with rec:
        if rec.problem:
            print(mcap_io.problem_note(rec, args.input), file=sys.stderr)
        device = pick_device(rec, getattr(args, "device", None))
        explicit = explicit_changes(args)
        if explicit:
            base = recorded_params(rec).get(device, EstimatorParams())
            try:
                params = params_from_args(args, base)
            except ValueError as exc:
                raise CliError(str(exc)) from None
        r = Reestimator.for_recording(rec, params, reproduce=not explicit, devices=[device])
        joint = getattr(args, "joint", None)
        summary = SummaryBuilder()
        try:
            rows, left_out = _write_csv(rec, r, device, joint, args.output, progress, summary)
        except OSError as exc:
            raise CliError(os_message(exc, args.output)) from None
        why = f": {load_samples(rec, device).why.reasons()}" if r.rejected else ""
    for w in r.warnings[:5]:
        print(f"warning: {w}", file=sys.stderr)
    for J, n in sorted(left_out.items()):
        which = "the columns' joint count" if joint is None else f"joint {joint}"
        print(
            f"warning: {n:,} samples of {device} with {J} joint{'s' * (J != 1)} (it restarted "
            f"with another joint count) are left out: not {which}"
            + ("; --joint J writes one joint of every sample that has it" if joint is None else ""),
            file=sys.stderr,
        )
    how = (
        describe_reproduction(rec.session, device, r)
        if not explicit
        else "with the given parameters"
    )
    print(
        f"wrote {args.output}: {rows} rows of {device} re-estimated {how}"
        + (f" ({r.rejected} samples rejected{why})" if r.rejected else ""),
        file=sys.stderr,
    )
    print(format_summary(summary.joints(), r._dev[device].params), file=sys.stderr)
    return 0


def _write_csv(
    rec: mcap_io.Recording,
    r: Reestimator,
    device: str,
    joint: int | None,
    output: str,
    progress: bool,
    summary: SummaryBuilder | None = None,
) -> tuple[int, dict[int, int]]:
    """Write the CSV; returns the rows written and, per other joint count, the samples left
    out because they have another joint count than the columns (a device that restarted with
    more or fewer joints: one CSV has one set of columns). ``summary`` gets the rows written."""
    from vdamp_dash.output_file import replacing

    topics = [wire.key(kind, device) for kind in ("sample", "estimate", "config")]
    rows = 0
    left_out: dict[int, int] = {}
    header: list[str] | None = None
    columns: tuple[list[str], list[int], int] | None = None
    with (
        replacing(output) as fh,
        _progress(sum(rec.counts.get(t, 0) for t in topics), "estimating", progress) as bar,
    ):
        writer = csv.writer(fh)

        def emit(blocks: list[Reestimates]) -> None:
            nonlocal rows, header, columns
            for b in blocks:
                J, n = b.out.damping.shape[1], b.out.weights.shape[-1]
                if columns is None:
                    if joint is not None and not 0 <= joint < J:
                        # (samples of a later joint count may have it: see at the end)
                        left_out[J] = left_out.get(J, 0) + len(b)
                        continue
                    js = [joint] if joint is not None else list(range(J))
                    opt = [c for c in _OPTIONAL_COLUMNS if getattr(b.samples[0], c) is not None]
                    per = ["position", "velocity", "torque", *opt, *estimate_columns(n)]
                    suffix = (lambda c, j: c) if len(js) == 1 else (lambda c, j: f"{c}_{j}")
                    header = ["t", "seq", "stamp_ns"] + [suffix(c, j) for j in js for c in per]
                    columns = (opt, js, J)
                    writer.writerow(header)
                opt, js, J0 = columns
                # all joints: the joint count of the columns; one joint: any that has it
                if J != J0 if joint is None else joint >= J:
                    left_out[J] = left_out.get(J, 0) + len(b)
                    continue
                o = b.out
                if summary is not None:
                    summary.add(b.velocity, b.torque, o, r._dev[device].params, js)
                for k, s in enumerate(b.samples):
                    row = [number((b.log_time[k] - rec.start_ns) / 1e9), s.seq, s.stamp_ns]
                    for j in js:
                        row += [number(s.position[j]), number(s.velocity[j]), number(s.torque[j])]
                        for c in opt:
                            v = getattr(s, c)
                            row.append("" if v is None else number(v[j]))
                        row += [
                            number(o.damping[k, j]),
                            number(o.torque_est[k, j]),
                            number(o.forgetting[k, j]),
                        ]
                        row += [number(x) for x in o.weights[k, j]]
                        row += ["" for _ in range(n - o.weights.shape[-1])]
                        row += [
                            number(o.damping_std[k, j]),
                            number(o.error[k, j]),
                            "1" if o.updated[k, j] else "0",
                        ]
                    writer.writerow(row)
                    rows += 1

        for chunk in rec.readable_chunks():
            with gc_paused():
                msgs = [m for m in rec.chunk_messages(chunk) if m.topic in topics]
                emit(r.feed(msgs))
            bar.update(len(msgs))
        emit(r.finish())
        if columns is None and joint is not None and left_out:
            top = max(left_out)
            raise CliError(f"--joint {joint}: {device} has joints 0 to {top - 1}")
        if rows == 0:  # (raised inside: the output is left as it was)
            why = load_samples(rec, device).why
            if why.count >= why.total:  # the reason is that no sample could be read
                raise CliError(f"{rec.name}: {why.describe(device)}")
            raise CliError(f"{rec.name}: no valid sample of {device} to estimate")
    return rows, left_out
