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

#: the device name D of `vdamp sim` and `vdamp demo` when no ``--device`` is given
DEFAULT_DEVICE = "rig1"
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


# Key expressions beside the five kinds: not message kinds of the contract, but spelled here too.

#: the estimator service's queryable of its state (recorded at the start of a recording)
STATE_SUFFIX = "estimator/state"
#: the simulator's excitation changes (an extension of the wire for the dashboard)
EXCITATION_SUFFIX = "sim/excitation"
#: a replay's re-estimates (the payload of an estimate)
REESTIMATE_SUFFIX = "reestimate"
#: the simulator's damping controller mode, ``{"closed_loop": bool}`` (docs/control.md)
CONTROLLER_SUFFIX = "sim/controller"
#: the extensions by name: name -> suffix
EXTENSIONS: dict[str, str] = {
    "state": STATE_SUFFIX,
    "excitation": EXCITATION_SUFFIX,
    "reestimate": REESTIMATE_SUFFIX,
    "controller": CONTROLLER_SUFFIX,
}
_EXTENSION_OF_SUFFIX = {v: k for k, v in EXTENSIONS.items()}
#: ``vdamp/{device}/estimator/state``, for ``str.format(device=...)`` (``"*"`` for every device)
STATE_KEY_TEMPLATE = f"{PREFIX}/{{device}}/{STATE_SUFFIX}"


def key_pattern(kind: str, device: str = "*") -> str:
    """The key expression of ``kind`` (one of :data:`KINDS` or :data:`EXTENSIONS`) for
    ``device``, which may also be the wildcard ``"*"`` (every device)."""
    suffix = _SUFFIX.get(kind) or EXTENSIONS.get(kind)
    if suffix is None:
        raise WireError(f"kind: must be one of {KINDS + tuple(EXTENSIONS)}, got {_show(kind)}")
    return f"{PREFIX}/{device if device == '*' else check_device(device)}/{suffix}"


def state_key(device: str) -> str:
    """``vdamp/<device>/estimator/state``: the queryable of an estimator's state."""
    return key_pattern("state", check_device(device))


def excitation_key(device: str) -> str:
    """``vdamp/<device>/sim/excitation``: where the simulator takes excitation changes."""
    return key_pattern("excitation", check_device(device))


def reestimate_key(device: str) -> str:
    """``vdamp/<device>/reestimate``: where a replay publishes its re-estimates."""
    return key_pattern("reestimate", check_device(device))


def parse_extension_key(keyexpr: object) -> tuple[str, str] | None:
    """``(device, name)`` of a key of :data:`EXTENSIONS` (``name`` one of its keys), or None.

    >>> parse_extension_key("vdamp/rig1/reestimate"), parse_extension_key("vdamp/rig1/sample")
    (('rig1', 'reestimate'), None)
    """
    parts = str(keyexpr).split("/", 2)
    if len(parts) == 3 and parts[0] == PREFIX and parts[2] in _EXTENSION_OF_SUFFIX:
        if _DEVICE_RE.fullmatch(parts[1]):
            return parts[1], _EXTENSION_OF_SUFFIX[parts[2]]
    return None
