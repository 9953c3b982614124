"""The damper's normal force from a topic of a ROS 2 bag, aligned to the JointState samples.

A JointState carries no normal force, which the identification of the friction model (eq. 23)
needs. A robot whose variable damper's normal force (the piezo or brake force, N) is logged in
the same bag names its topic, of one of these types:

- ``std_msgs/msg/Float64``: the force is ``data``;
- ``std_msgs/msg/Float64MultiArray``: ``data[index]``;
- ``sensor_msgs/msg/JointState``: the ``effort`` of one joint (by name, in every message), which
  may be a pseudo-joint on ``/joint_states`` itself, as ros2_control publishes a GPIO or a
  sensor state interface.

The time of a force is the ``header.stamp`` of a JointState (its log time where the stamp is
zero) and the log time of the others (they have no header): the same clock as the samples'
``stamp_ns`` (:mod:`vdamp_dash.ros.bag`) where both have headers or both have none. Sample
:math:`k` at time :math:`t_k` gets the latest force at or before it,

.. math::

    F_{n,k} = F(\\tau_m), \\qquad m = \\max\\{m : \\tau_m \\le t_k\\},

kept when :math:`t_k - \\tau_m \\le` the tolerance; a sample before the first force, or whose
latest force is older than the tolerance, is skipped and counted with that reason. No I/O here:
:mod:`vdamp_dash.ros.identify_bag` reads the bag.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from vdamp_dash.ros import cdr

FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_STATE = "sensor_msgs/msg/JointState"
#: the message types a normal force is read from
TYPES = (FLOAT64, FLOAT64_MULTI_ARRAY, JOINT_STATE)


class ForceError(ValueError):
    """A force topic that cannot be read as asked: the message names the flag or the field."""


@dataclass(frozen=True)
class ForceSource:
    """Where the normal force is: ``topic``, and ``index`` (Float64MultiArray, default 0) or
    ``joint`` (JointState, required); a force is kept for the samples up to ``tolerance_s``
    after it."""

    topic: str
    index: int | None = None
    joint: str | None = None
    tolerance_s: float = 0.05

    def __post_init__(self) -> None:
        if not self.topic:
            raise ForceError("--normal-force-topic: empty; name the topic of the normal force")
        if self.index is not None and self.index < 0:
            raise ForceError(f"--normal-force-index {self.index}: must be >= 0")
        if not (np.isfinite(self.tolerance_s) and self.tolerance_s >= 0):
            raise ForceError(
                f"--normal-force-tolerance {self.tolerance_s}: must be a finite time >= 0 s"
            )

    @property
    def tolerance_ns(self) -> int:
        return int(round(self.tolerance_s * 1e9))

    def check_type(self, msgtype: str | None) -> None:
        """ForceError unless the flags fit the topic's type (the caller adds the bag's topics)."""
        if msgtype not in TYPES:
            raise ForceError(
                f"--normal-force-topic {self.topic}: is {msgtype or 'of several types'}; the "
                f"normal force is read from {', '.join(TYPES)}"
            )
        if self.index is not None and msgtype != FLOAT64_MULTI_ARRAY:
            raise ForceError(
                f"--normal-force-index: for a {FLOAT64_MULTI_ARRAY}; {self.topic} is {msgtype}"
            )
        if self.joint is not None and msgtype != JOINT_STATE:
            raise ForceError(
                f"--normal-force-joint: for a {JOINT_STATE}; {self.topic} is {msgtype}"
            )
        if self.joint is None and msgtype == JOINT_STATE:
            raise ForceError(
                f"--normal-force-topic {self.topic}: a {JOINT_STATE}; name the joint whose "
                "effort is the normal force with --normal-force-joint NAME"
            )


@dataclass
class ForceSeries:
    """The forces of one topic, sorted by time (stable: of equal times the last logged is
    last), the messages that gave none counted by reason."""

    topic: str
    msgtype: str
    clock: str  # "header.stamp" or "log time"
    time_ns: npt.NDArray[np.int64]
    value: npt.NDArray[np.float64]
    messages: int = 0
    skipped: Counter[str] = field(default_factory=Counter)

    def notes(self) -> list[str]:
        if not self.skipped:
            return []
        top = "; ".join(f"{r} ({k:,})" for r, k in self.skipped.most_common(4))
        more = len(self.skipped) - 4
        return [
            f"normal force: skipped {sum(self.skipped.values()):,} of {self.messages:,} "
            f"messages of {self.topic}: {top}" + (f"; and {more} other reasons" if more > 0 else "")
        ]


def force_series(
    source: ForceSource,
    msgtype: str,
    payloads: Sequence[bytes],
    log_times: Sequence[int],
    log_clock: bool = False,
) -> ForceSeries:
    """The :class:`ForceSeries` of the CDR ``payloads`` of ``source.topic`` (of ``msgtype``)
    received at ``log_times`` (ns), timed by their log time where ``log_clock``. A message without a finite force (undecodable, no such
    index or joint, NaN) is counted in ``skipped`` with the reason naming the field. Raises
    :class:`vdamp_dash.ros.cdr.EncodingRefused` for a payload that is not little-endian CDR."""
    source.check_type(msgtype)
    n = len(payloads)
    logt = np.asarray(log_times, dtype=np.int64).reshape(n)
    value = np.full(n, np.nan)
    reason: list[str | None] = [None] * n
    clock = "log time"
    time = logt.copy()
    if msgtype == JOINT_STATE:
        assert source.joint is not None
        d = cdr.decode_joint_states(payloads, [source.joint], need=("effort",))
        value[d.ok] = d.effort[d.ok, 0]
        reason = [r if not good else None for r, good in zip(d.reason, d.ok.tolist(), strict=True)]
        if not log_clock:
            time = np.where(d.stamp_ns == 0, logt, d.stamp_ns)
            clock = "header.stamp"
    else:
        index = source.index or 0
        for i, data in enumerate(payloads):
            try:
                if msgtype == FLOAT64:
                    v = cdr.decode_float64(data)
                else:
                    arr = cdr.decode_float64_multi_array(data)
                    if index >= arr.size:
                        reason[i] = f"data: {arr.size} values, no index {index}"
                        continue
                    v = float(arr[index])
            except cdr.EncodingRefused:
                raise
            except cdr.CdrError as exc:
                reason[i] = f"malformed CDR: {exc}"
                continue
            if not np.isfinite(v):
                where = "data" if msgtype == FLOAT64 else f"data[{index}]"
                reason[i] = f"{where}: {v}"
                continue
            value[i] = v
    good = np.isfinite(value)
    order = np.argsort(time[good], kind="stable")
    return ForceSeries(
        topic=source.topic,
        msgtype=msgtype,
        clock=clock,
        time_ns=time[good][order],
        value=value[good][order],
        messages=n,
        skipped=Counter(r for r in reason if r),
    )


@dataclass
class Aligned:
    """The force of each sample (NaN where none), which samples have one, and why the others
    do not."""

    force: npt.NDArray[np.float64]
    ok: npt.NDArray[np.bool_]
    skipped: Counter[str]


def align(sample_ns: npt.ArrayLike, series: ForceSeries, tolerance_ns: int) -> Aligned:
    """Each sample's latest force at or before it, within ``tolerance_ns`` (the module's
    equation); the samples without one are counted by reason."""
    t = np.asarray(sample_ns, dtype=np.int64).ravel()
    m = np.searchsorted(series.time_ns, t, side="right") - 1
    before = m < 0
    age = np.where(before, 0, t - series.time_ns[np.maximum(m, 0)])
    stale = ~before & (age > tolerance_ns)
    ok = ~before & ~stale
    force = np.full(t.size, np.nan)
    force[ok] = series.value[m[ok]]
    skipped: Counter[str] = Counter()
    if before.any():
        skipped[
            f"normal force: none at or before the sample ({series.topic}, by {series.clock})"
        ] = int(before.sum())
    if stale.any():
        skipped[
            f"normal force: the latest is more than {tolerance_ns / 1e9:g} s before the sample "
            "(--normal-force-tolerance)"
        ] = int(stale.sum())
    return Aligned(force, ok, skipped)
