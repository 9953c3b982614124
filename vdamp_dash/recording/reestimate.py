"""Re-estimation: the estimator service re-run on a recording's messages, without I/O.

:class:`Reestimator` is a sans-IO replica of what ``vdamp estimator``
(:class:`vdamp_dash.device_policy.DeviceEstimator`) does with the messages of a device, by the
same rules (:mod:`vdamp_dash.device_policy`): it decodes samples as the wire does (rejects what
the wire rejects), ignores duplicate and late ones, resets at a device restart and when the
estimator diverges, starts afresh for another joint count, runs a
:class:`estimator.DampingEstimator`, applies ``vdamp/D/estimator/config`` messages and encodes
the estimates as the service does. Fed with a recording, from the estimator state the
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
Samples are decoded with the wire's typed ``msgspec`` decoder
(:func:`vdamp_dash.wire.read_sample`: anything it does not accept goes to the wire's full
decoder, which has the last word); with :attr:`Reestimator.lean`, samples whose recorded
estimates vouch for them are decoded only as far as the recursion needs
(:func:`vdamp_dash.device_policy.read_motion`). The recursion runs on blocks
(:meth:`DampingEstimator.run`), estimate payloads are encoded with the fields, order and numbers
of :meth:`vdamp_dash.wire.Estimate.to_json`, and the garbage collector is paused per chunk
(:func:`gc_paused`).
"""

from __future__ import annotations

import gc
from collections import deque
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from itertools import chain, islice
from typing import Any

import msgspec
import numpy as np
import numpy.typing as npt

from estimator import DampingEstimator, EstimatorParams
from estimator import Estimate as BlockEstimate
from vdamp_dash import wire
from vdamp_dash.device_policy import (
    ACCEPTED,
    admit,
    admit_run,
    all_finite,
    apply_config,
    joint_count_changed,
    motion_decoder,
    read_motion,
)
from vdamp_dash.device_policy import encode_estimates as encode_estimates  # (its old home)
from vdamp_dash.live.service import Seq, SeqTracker
from vdamp_dash.recording.arrays import EstimateArrays, _progress
from vdamp_dash.recording.format import RecordedMessage
from vdamp_dash.recording.reader import Recording
from vdamp_dash.recording.session import params_from_dict, recorded_params, restore_state

FloatArray = npt.NDArray[np.float64]

#: samples held back waiting for their recorded estimates before they are estimated anyway
PENDING_LIMIT = 10_000
#: samples estimated in one call of the recursion
BLOCK = 4096

# --------------------------------------------------------------------------------------------
# Decoding samples and estimates fast, with the wire's rules (vdamp_dash.wire's fast paths)
# --------------------------------------------------------------------------------------------

DecodedSample = wire.SampleFields
DecodedEstimate = wire.EstimateFields
decode_sample = wire.read_sample
decode_estimate = wire.read_estimate


class _SeqRev(msgspec.Struct):
    """The ``seq`` and ``config_rev`` of an estimate (other fields skipped)."""

    seq: int
    config_rev: int


_seq_rev_decoder = msgspec.json.Decoder(_SeqRev)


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
        rec: Recording,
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
                "est": None if est is None else (est.joints, est.params, est.get_state()),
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
                joints, params, state = d["est"]
                st.est = DampingEstimator(params, joints)
                st.est.set_state(state)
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

    def feed(self, messages: Sequence[RecordedMessage]) -> list[Reestimates]:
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
        samples: dict[str, tuple[list[int], list[RecordedMessage]]] = {}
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
        self, st: _Device, device: str, index: list[int], msgs: list[RecordedMessage]
    ) -> None:
        """Queue a device's samples (``index``: their message indices): in one go when each
        decodes and they simply continue the sequence (the common case), else one by one
        (:meth:`_on_sample`, which also counts the rejected and ignored ones)."""
        dec = motion_decoder.decode if self.lean and st.follow_revs else decode_sample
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
        device's joint count and boot id (:func:`~vdamp_dash.device_policy.admit_run`); if so
        they are taken (what :meth:`_on_sample` does with each such sample, done for all at
        once)."""
        if not admit_run(st.tracker, st.joints, decoded):
            return False
        st.started = True
        self.samples += len(decoded)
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
            s = read_motion(data)
        if s is None:
            try:
                s = decode_sample(data)
            except wire.WireError:
                self.rejected += 1
                return
        joints = len(s.velocity)
        # as the service: another joint count is a fresh estimator and sequence
        fresh = joint_count_changed(st.tracker, st.joints, joints)
        st.joints = joints
        seq = s.seq
        verdict, _ = admit(st.tracker, seq, s.boot)
        restart = False
        if verdict is not Seq.NEXT:
            if verdict not in ACCEPTED:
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
        try:
            st.params = apply_config(st.params, st.est, cfg)
        except ValueError as exc:
            self._warn(f"config {dict(cfg.params)} not applied: {exc}")
            return
        if st.est is None and cfg.reset:
            st.snapshot = None  # the recorded state is not where the estimator starts from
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
            if not all_finite(out, est):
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
            if all_finite(o, est):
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


def reestimate(
    rec: Recording,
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
