"""The device's safety envelope: what it does with any reference, from anyone, at any rate.

A sans-IO core (no network, no clock of its own: every call takes ``now``, seconds of a
monotonic clock) that :class:`vdamp_dash.live.publisher.DevicePublisher` wraps, and that a driver in
another language copies line by line (``docs/safety.md``):

- :class:`SafetyLimits`: the device's limits (``--damping-range``, ``--max-slew``,
  ``--max-reference-rate``, ``--max-lease``, ``--require-lease``).
- :class:`ReferenceGate`: :meth:`~ReferenceGate.decide` takes ``(now, reference)`` and accepts
  or refuses it with a reason, in this order: the joint, the damping range over the whole
  profile, the lease, the owner (one controller at a time), the rate. Only an accepted
  reference changes the gate's state (the owner, the lease, the rate budget).
  :meth:`~ReferenceGate.expire` says when a lease ran out (the device then returns to its start
  profile).
- :class:`ReferenceFollower`: the damping a device follows, each joint's profile evaluated
  (``sim.profiles``) and slew-limited (:func:`sim.profiles.slew_limit`) on the device's clock.

The rate limit is a token bucket per sender (its ``owner``; every reference without one is the
same, anonymous, sender), at most :data:`MAX_SENDERS` of them at once: each holds at most
``max_reference_rate`` tokens (one second's worth, at least one), refilled at
``max_reference_rate`` per second; an accepted reference takes one. A flood is refused beyond
that and spends only its own sender's budget, so an operator's reference is never refused
because of another sender's flood; and because nothing is queued, the reference that passes is
the newest. The whole device accepts at most ``MAX_SENDERS * max_reference_rate`` a second.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from sim.profiles import Profile, profile_from_dict, slew_limit
from vdamp_dash import wire

FloatArray = npt.NDArray[np.float64]

#: the most senders (owners, the anonymous one included) with a rate budget at once
MAX_SENDERS = 16
#: the start profile of a device that names none: constant 3 N m s/rad (the simulator's default)
DEFAULT_START = {"profile": "constant", "value": 3.0}


def _positive(name: str, value: Any, hi: float = math.inf, inf_ok: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{name}: must be a number, got {value!r}")
    value = float(value)
    if math.isnan(value) or not value > 0 or (math.isinf(value) and not inf_ok):
        what = "a number > 0 (inf: no limit)" if inf_ok else "a finite number > 0"
        raise ValueError(f"{name}: must be {what}, got {value!r}")
    if value > hi:
        raise ValueError(f"{name}: must be at most {hi:g}, got {value:g}")
    return value


@dataclass(frozen=True)
class SafetyLimits:
    """A device's limits on the references it follows (defaults: a bench actuator's).

    Parameters
    ----------
    damping_range : (float, float)
        ``(lo, hi)``, N m s/rad, within the wire's [0, 100]: a profile that leaves it anywhere
        (``sim.profiles``' ``bounds()``) is refused whole. Default (0, 20).
    max_slew : float
        Fastest change of the damping followed, N m s/rad per second (``inf``: none). Default 20
        (a step from 3 to 8 takes 0.25 s).
    max_reference_rate : float
        References accepted per second from each sender (``owner``; those without one are one
        sender), on average (``inf``: no limit); the excess is refused. Default 20.
    max_lease : float
        Longest ``lease_s`` accepted, s, at most the wire's 3600. Default 10.
    require_lease : bool
        Refuse references without ``lease_s``. Default True (a real actuator).
    """

    damping_range: tuple[float, float] = (0.0, 20.0)
    max_slew: float = 20.0
    max_reference_rate: float = 20.0
    max_lease: float = 10.0
    require_lease: bool = True

    def __post_init__(self) -> None:
        try:
            lo, hi = (float(x) for x in self.damping_range)
        except (TypeError, ValueError):
            raise ValueError(
                f"damping_range: must be two numbers (lo, hi), got {self.damping_range!r}"
            ) from None
        if not 0.0 <= lo < hi <= wire.LIMIT_DAMPING:
            raise ValueError(
                f"damping_range: must be lo < hi within [0, {wire.LIMIT_DAMPING:g}] N m s/rad, "
                f"got [{lo:g}, {hi:g}]"
            )
        object.__setattr__(self, "damping_range", (lo, hi))
        put = object.__setattr__
        put(self, "max_slew", _positive("max_slew", self.max_slew, inf_ok=True))
        rate = _positive("max_reference_rate", self.max_reference_rate, inf_ok=True)
        put(self, "max_reference_rate", rate)
        put(self, "max_lease", _positive("max_lease", self.max_lease, wire.LIMIT_LEASE))
        if not isinstance(self.require_lease, bool):
            raise ValueError(f"require_lease: must be True or False, got {self.require_lease!r}")

    @classmethod
    def wire_only(cls) -> SafetyLimits:
        """No limits beyond the wire's: [0, 100], no slew or rate limit, leases up to 3600 s and
        not required (the simulator in-process, where tests compare it with an offline rig)."""
        return cls((0.0, wire.LIMIT_DAMPING), math.inf, math.inf, wire.LIMIT_LEASE, False)

    def to_dict(self) -> dict[str, Any]:
        """The status' ``limits`` object (``null`` for no limit)."""
        return {
            "damping_range": list(self.damping_range),
            "max_slew": None if math.isinf(self.max_slew) else self.max_slew,
            "max_reference_rate": (
                None if math.isinf(self.max_reference_rate) else self.max_reference_rate
            ),
            "max_lease": self.max_lease,
            "require_lease": self.require_lease,
        }

    def check_profile(self, profile: Profile) -> None:
        """Raise :class:`ValueError` if ``profile`` leaves :attr:`damping_range` anywhere."""
        lo, hi = self.damping_range
        p_lo, p_hi = profile.bounds()
        if p_lo < lo or p_hi > hi:
            bad = p_lo if p_lo < lo else p_hi
            raise ValueError(
                f"damping: the profile reaches {bad:g} N m s/rad, outside this device's "
                f"range [{lo:g}, {hi:g}] (--damping-range)"
            )


@dataclass(frozen=True)
class Verdict:
    """What :meth:`ReferenceGate.decide` made of a reference."""

    #: the reference may be followed
    accepted: bool
    #: why it was refused (``"field: reason"``), None if accepted
    reason: str | None = None
    #: the profile to follow (accepted only)
    profile: Profile | None = None
    #: the owner whose running lease this reference took over (``"take": true``), if any
    taken_from: str | None = None


class ReferenceGate:
    """Accept or refuse each reference; hold the owner and the lease.

    Parameters
    ----------
    limits : SafetyLimits
    joints : int
        The device's number of joints (a reference for a joint it does not have is refused).
    now : float
        The clock's time at start (s; the rate budget starts full).
    """

    def __init__(self, limits: SafetyLimits, joints: int, now: float) -> None:
        self.limits = limits
        self.joints = joints
        #: who holds control while :attr:`lease_until` is in the future (None: anyone)
        self.owner: str | None = None
        #: when the running lease ends (None: no lease runs)
        self.lease_until: float | None = None
        rate = limits.max_reference_rate
        self._capacity = max(1.0, rate) if not math.isinf(rate) else math.inf
        #: sender -> (tokens, when they were counted); a sender not in it has a full bucket
        self._buckets: dict[str | None, tuple[float, float]] = {}
        #: a lease ran out that :meth:`expire` has not reported yet
        self._ran_out = False

    def lease_left(self, now: float) -> float | None:
        """Seconds of the running lease left, None if none runs."""
        return None if self.lease_until is None else max(0.0, self.lease_until - now)

    def decide(self, now: float, ref: wire.Reference) -> Verdict:
        """Accept or refuse ``ref`` (already valid on the wire) at time ``now``."""
        lim = self.limits
        if ref.joint is not None and ref.joint >= self.joints:
            return Verdict(
                False,
                f"joint: must be in [0, {self.joints - 1}] ({self.joints} joints), got {ref.joint}",
            )
        try:
            profile = profile_from_dict(ref.profile_dict())
            lim.check_profile(profile)
        except ValueError as exc:
            return Verdict(False, str(exc))
        if ref.lease_s is None and lim.require_lease:
            return Verdict(False, "lease_s: required by this device (--require-lease)")
        if ref.lease_s is not None and ref.lease_s > lim.max_lease:
            return Verdict(
                False,
                f"lease_s: at most {lim.max_lease:g} s on this device (--max-lease), "
                f"got {ref.lease_s:g}",
            )
        self._lapse(now)
        taken_from = None
        if self.lease_until is not None and ref.owner != self.owner:
            if not ref.take:
                return Verdict(
                    False,
                    f"owner: control is held by {_name(self.owner)} for another "
                    f'{self.lease_until - now:.1f} s (send "take": true to take it)',
                )
            taken_from = _name(self.owner)
        refused = self._take_token(now, ref.owner)
        if refused is not None:
            return Verdict(False, refused)
        if ref.lease_s is not None:
            self.owner, self.lease_until = ref.owner, now + ref.lease_s
        else:  # holds until the next one: nobody holds control
            self.owner, self.lease_until = None, None
        return Verdict(True, None, profile, taken_from)

    def expire(self, now: float) -> bool:
        """True once for each lease that has run out by ``now`` (then nobody holds control,
        and the device returns to its start profile), also one that :meth:`decide` found
        run out first: the return to the start profile is never lost."""
        self._lapse(now)
        ran_out, self._ran_out = self._ran_out, False
        return ran_out

    def _lapse(self, now: float) -> None:
        if self.lease_until is not None and now >= self.lease_until:
            self.owner, self.lease_until = None, None
            self._ran_out = True

    def _take_token(self, now: float, sender: str | None) -> str | None:
        """Take one token of ``sender``'s bucket; the reason of a refusal, or None."""
        cap = self._capacity
        if math.isinf(cap):
            return None
        rate = self.limits.max_reference_rate
        buckets = self._buckets
        if sender not in buckets and len(buckets) >= MAX_SENDERS:
            for key, (tokens, at) in list(buckets.items()):
                if tokens + (now - at) * rate >= cap:  # idle: it would start full anyway
                    del buckets[key]
            if len(buckets) >= MAX_SENDERS:
                return f"rate: more than {MAX_SENDERS} senders at once"
        tokens, at = buckets.get(sender, (cap, now))
        tokens = min(cap, tokens + (now - at) * rate)
        if tokens < 1.0:
            buckets[sender] = (tokens, now)
            return (
                f"rate: more than {rate:g} references per second from {_name(sender)} "
                "(--max-reference-rate)"
            )
        buckets[sender] = (tokens - 1.0, now)
        return None


def _name(owner: str | None) -> str:
    return "an anonymous sender" if owner is None else repr(owner)


class ReferenceFollower:
    """The damping each joint follows: its profile since it was set, slew-limited.

    For a driver that does not evaluate profiles itself: :meth:`set` at each accepted reference
    (and at the start profile when a lease runs out), :meth:`value` once per control step.

    .. math:: d(t) = \\mathrm{slew}(d(t - \\Delta t), r(t - t_0), S\\,\\Delta t)

    with :math:`r` the profile set at :math:`t_0`, :math:`S` = ``max_slew`` and
    :func:`sim.profiles.slew_limit` as :math:`\\mathrm{slew}`.
    """

    def __init__(self, joints: int, start: Sequence[Profile], max_slew: float, now: float) -> None:
        self.max_slew = max_slew
        default = profile_from_dict(DEFAULT_START)
        self._profiles: list[tuple[Profile, float]] = [(default, now)] * joints
        for p in start:
            self.set(now, p)
        self._value = self._target(now)
        self._t = now

    def set(self, now: float, profile: Profile) -> None:
        """Follow ``profile`` (on its ``joint``, or every joint) from ``now`` on."""
        if profile.joint is None:
            self._profiles = [(profile, now)] * len(self._profiles)
        else:
            self._profiles[profile.joint] = (profile, now)

    def value(self, now: float) -> FloatArray:
        """The damping to follow at ``now`` (J,), N m s/rad; ``now`` never goes back."""
        dt = max(0.0, now - self._t)
        target = self._target(now)[None, :]
        self._value = slew_limit(self._value, target, self.max_slew * dt)[0]
        self._t = max(self._t, now)
        return self._value.copy()

    def _target(self, now: float) -> FloatArray:
        return np.array([float(p.value(now - t0)) for p, t0 in self._profiles])


def start_profiles(
    start: wire.Reference | Mapping[str, Any] | Sequence[wire.Reference | Mapping[str, Any]] | None,
    joints: int,
    limits: SafetyLimits,
) -> tuple[Profile, ...]:
    """The start profile(s) as ``sim.profiles`` profiles, checked against ``limits``.

    ``start`` is one reference (or profile dict) for every joint, a sequence of them (each with
    its ``joint``, or the first for every joint), or None (:data:`DEFAULT_START`). A
    :class:`ValueError` names what is wrong.
    """
    if start is None:
        start = DEFAULT_START
    items = [start] if isinstance(start, wire.Reference | Mapping) else list(start)
    if not items:
        raise ValueError("start_profile: must name at least one profile")
    out = []
    for item in items:
        d = item if isinstance(item, Mapping) else {**item.profile_dict(), "joint": item.joint}
        if isinstance(d, Mapping) and d.get("joint") is None:
            d = {k: v for k, v in d.items() if k != "joint"}
        try:
            p = profile_from_dict(d)
            if p.joint is not None and p.joint >= joints:
                raise ValueError(f"joint: must be in [0, {joints - 1}], got {p.joint}")
            limits.check_profile(p)
        except ValueError as exc:
            raise ValueError(f"start_profile: {exc}") from None
        out.append(p)
    return tuple(out)
