"""The dashboard's side of one controller at a time: leased references, renewals, who controls.

Every reference the dashboard sends is leased (:data:`LEASE_S`) under an owner id of its own
(``dash-`` and 6 hex digits, one per dashboard process), and renewed every :data:`RENEW_S`
while a tab is open, so a dashboard that is killed, or whose tabs are all closed, leaves the
device on its start profile within the lease (``docs/safety.md``). No I/O here: the dashboard
calls :meth:`ControlLease.due` from its refresh loop and sends what it returns.
"""

from __future__ import annotations

import dataclasses
import secrets
from collections.abc import Mapping
from typing import Any

from vdamp_dash import wire
from vdamp_dash.dashboard.gui import md_text

#: seconds each reference of the dashboard holds unless renewed
LEASE_S = 2.0
#: seconds between renewals (a few per lease: one lost or refused renewal does not end it)
RENEW_S = 0.5


def new_owner_id() -> str:
    """``dash-`` and 6 random hex digits."""
    return f"dash-{secrets.token_hex(3)}"


class ControlLease:
    """The references this dashboard holds leased, one per device, and what to renew when.

    Parameters
    ----------
    owner : str, optional
        The owner id of the references (default :func:`new_owner_id`).
    """

    def __init__(self, owner: str | None = None) -> None:
        self.owner = owner if owner is not None else new_owner_id()
        #: device -> (the last reference sent, when it was last sent or renewed)
        self._held: dict[str, tuple[wire.Reference, float]] = {}
        #: device -> the owner that took control from this dashboard
        self.taken_by: dict[str, str] = {}

    def lease(self, ref: wire.Reference, take: bool = False) -> wire.Reference:
        """``ref`` leased for :data:`LEASE_S` under :attr:`owner` (``take``: take control)."""
        return dataclasses.replace(ref, lease_s=LEASE_S, owner=self.owner, take=take)

    def sent(self, device: str, ref: wire.Reference, now: float) -> None:
        """``ref`` (from :meth:`lease`) went to ``device`` at ``now``: renew it from now on."""
        self._held[device] = (dataclasses.replace(ref, take=False), now)
        self.taken_by.pop(device, None)

    def holds(self, device: str) -> bool:
        return device in self._held

    def due(self, now: float, tab_open: bool) -> list[tuple[str, wire.Reference]]:
        """The renewals to send now: (device, reference) whose last send is :data:`RENEW_S`
        old; none while no tab is open (the leases then run out)."""
        if not tab_open:
            return []
        out = []
        for device, (ref, at) in list(self._held.items()):
            if now - at >= RENEW_S:
                self._held[device] = (ref, now)
                out.append((device, ref))
        return out

    def observe(self, device: str, extra: Mapping[str, Any]) -> None:
        """A status of ``device``: if another owner holds control, stop renewing (the device
        would refuse the renewals) and remember who took it."""
        holder = extra.get("owner")
        if isinstance(holder, str) and holder != self.owner and device in self._held:
            del self._held[device]
            self.taken_by[device] = holder

    def describe(self, device: str, extra: Mapping[str, Any]) -> str:
        """Markdown: who controls ``device``, the lease left and the device's limits (from its
        status ``extra``; an owner's name from the wire shown as itself, :func:`md_text`)."""
        holder = extra.get("owner")
        left = extra.get("lease_left_s")
        if holder == self.owner:
            who = "**this dashboard**"
        elif isinstance(holder, str):
            who = f"**{md_text(holder)}**"
        elif isinstance(left, int | float):
            who = "an anonymous sender"
        else:
            who = "nobody (no lease runs)"
        line = f"control: {who}"
        if isinstance(left, int | float):
            line += f" · lease {left:.1f} s"
        taken = self.taken_by.get(device)
        if taken is not None:
            line += f"  \ncontrol taken by **{md_text(taken)}**"
        lim = extra.get("limits")
        if isinstance(lim, Mapping):
            rng = lim.get("damping_range")
            parts = []
            if isinstance(rng, list) and len(rng) == 2:
                parts.append(f"damping {rng[0]:g}–{rng[1]:g} N m s/rad")
            for key, fmt in (
                ("max_slew", "slew ≤ {:g}/s"),
                ("max_reference_rate", "≤ {:g} references/s"),
                ("max_lease", "lease ≤ {:g} s"),
            ):
                value = lim.get(key)
                if isinstance(value, int | float):
                    parts.append(fmt.format(value))
            if lim.get("require_lease") is True:
                parts.append("lease required")
            if parts:
                line += "  \nlimits: " + " · ".join(parts)
        return line

    def held_by_other(self, extra: Mapping[str, Any]) -> str | None:
        """The owner holding control if it is not this dashboard, else None."""
        holder = extra.get("owner")
        return holder if isinstance(holder, str) and holder != self.owner else None


def device_safety(statuses: Mapping[str, Any]) -> Mapping[str, Any] | None:
    """The status ``extra`` of a device's own status (the one with ``limits``: ``vdamp sim``'s
    or a ``DevicePublisher``'s), or None."""
    for st in statuses.values():
        extra = getattr(getattr(st, "status", None), "extra", None)
        if isinstance(extra, Mapping) and isinstance(extra.get("limits"), Mapping):
            return extra
    return None
