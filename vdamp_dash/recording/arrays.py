"""A device's recorded samples and estimates as arrays (what ``vdamp report``, ``identify`` read).

:func:`load_samples` and :func:`load_estimates` decode every message of a device's topic with
the wire's decoders and stack the valid ones into (T, J) arrays; :class:`Rejections` counts the
others and says why (not JSON, rejected by the wire, another joint count).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from vdamp_dash import wire
from vdamp_dash.errors import CliError
from vdamp_dash.recording.reader import Recording

FloatArray = npt.NDArray[np.float64]

decode_sample = wire.read_sample
decode_estimate = wire.read_estimate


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


def encoding_of(rec: Recording, topic: str) -> str:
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
    rec: Recording,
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
    rec: Recording, device: str, *, t0_ns: int | None = None, progress: bool = False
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


def pick_device(rec: Recording, device: str | None) -> str:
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
