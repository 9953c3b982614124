"""Every key expression of vdamp and its parser.

The five kinds of the contract (``vdamp/D/sample`` ...), the wildcards the recorder and the
dashboard subscribe to, and the extensions that are not message kinds of the contract: the
estimator's state queryable, the simulator's excitation and a replay's re-estimates.
"""

from __future__ import annotations

import re

from vdamp_dash.wire.check import WireError, _show

PREFIX = "vdamp"
#: the message kinds, in data-flow order
KINDS: tuple[str, ...] = ("sample", "estimate", "reference", "config", "status")
_SUFFIX: dict[str, str] = {
    "sample": "sample",
    "estimate": "estimate",
    "reference": "reference",
    "config": "estimator/config",
    "status": "status",
}
_KIND_OF_SUFFIX: dict[str, str] = {v: k for k, v in _SUFFIX.items()}

#: every vdamp key expression (what the recorder subscribes to)
ALL = "vdamp/**"
ALL_SAMPLES = "vdamp/*/sample"
ALL_ESTIMATES = "vdamp/*/estimate"
ALL_REFERENCES = "vdamp/*/reference"
ALL_CONFIGS = "vdamp/*/estimator/config"
ALL_STATUS = "vdamp/*/status"

_DEVICE_RE = re.compile(r"[A-Za-z0-9_.-]{1,64}")


def check_device(device: str) -> str:
    """Return ``device`` if it is a valid device name, else raise :class:`WireError`.

    A device name is one key chunk of 1 to 64 characters from ``[A-Za-z0-9_.-]``.
    """
    if not isinstance(device, str) or not _DEVICE_RE.fullmatch(device):
        raise WireError(
            f"device: must be 1 to 64 characters from [A-Za-z0-9_.-], got {_show(device)}"
        )
    return device


def key(kind: str, device: str) -> str:
    """The key expression on which messages of ``kind`` about ``device`` are published."""
    try:
        suffix = _SUFFIX[kind]
    except KeyError:
        raise WireError(f"kind: must be one of {KINDS}, got {_show(kind)}") from None
    return f"{PREFIX}/{check_device(device)}/{suffix}"


def sample_key(device: str) -> str:
    """``vdamp/<device>/sample``."""
    return key("sample", device)


def estimate_key(device: str) -> str:
    """``vdamp/<device>/estimate``."""
    return key("estimate", device)


def reference_key(device: str) -> str:
    """``vdamp/<device>/reference``."""
    return key("reference", device)


def config_key(device: str) -> str:
    """``vdamp/<device>/estimator/config``."""
    return key("config", device)


def status_key(device: str) -> str:
    """``vdamp/<device>/status``."""
    return key("status", device)


def parse_key(keyexpr: object) -> tuple[str, str]:
    """Split a vdamp key expression into ``(device, kind)``.

    Parameters
    ----------
    keyexpr : str or zenoh.KeyExpr
        A concrete key expression such as ``"vdamp/rig1/sample"``.

    Raises
    ------
    WireError
        If ``keyexpr`` is not one of the five vdamp key expressions.
    """
    text = str(keyexpr)
    parts = text.split("/", 2)
    if len(parts) == 3 and parts[0] == PREFIX and parts[2] in _KIND_OF_SUFFIX:
        if _DEVICE_RE.fullmatch(parts[1]):
            return parts[1], _KIND_OF_SUFFIX[parts[2]]
    raise WireError(
        f"key: {_show(text)} is not vdamp/<device>/"
        "{sample,estimate,reference,estimator/config,status}"
    )


def device_of(keyexpr: object) -> str:
    """The device of a vdamp key expression: ``device_of("vdamp/rig1/sample") == "rig1"``."""
    return parse_key(keyexpr)[0]


def kind_of(keyexpr: object) -> str:
    """The message kind of a vdamp key expression, one of :data:`KINDS`."""
    return parse_key(keyexpr)[1]
