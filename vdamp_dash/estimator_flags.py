"""Command-line flags for every :class:`estimator.EstimatorParams` field.

``--lambda-min 0.95``, ``--order 3``, ``--variant paper``, ... generated from the dataclass, so a
new parameter is a new flag with no change here; each flag's help is the first sentence of the
field's entry in the dataclass's docstring (:func:`field_help`). Used by ``vdamp estimate``,
``vdamp estimator``, ``vdamp replay``, ``vdamp report`` and the benchmarks.
"""

from __future__ import annotations

import argparse
import inspect
import re
from dataclasses import fields

from estimator import VARIANTS, EstimatorParams

_DEFAULTS = EstimatorParams()


def field_help() -> dict[str, str]:
    """Field name -> the first sentence of its entry under ``Parameters`` in the docstring of
    :class:`EstimatorParams` (numpydoc, ``name : type`` then the indented text), without the
    reST markup. KeyError names a field the docstring does not describe."""
    doc = inspect.getdoc(EstimatorParams) or ""
    section = doc.split("Parameters\n----------\n", 1)[-1]
    entries: dict[str, str] = {}
    name = None
    for line in section.splitlines():
        head = re.fullmatch(r"(\w+) : .+", line)
        if head:
            name = head.group(1)
            entries[name] = ""
        elif name and line.startswith(" "):
            entries[name] += " " + line.strip()
        elif line.strip():
            name = None
    helps = {}
    for f in fields(EstimatorParams):
        if f.name not in entries:
            raise KeyError(f"{f.name}: no entry in the docstring of EstimatorParams")
        text = entries[f.name].strip().replace("``", "")
        helps[f.name] = re.split(r"(?<=[^.]\.)\s+(?=[A-Z`\"])", text, maxsplit=1)[0].rstrip(".")
    return helps


def add_estimator_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("estimator parameters (EstimatorParams; paper's defaults)")
    helps = field_help()
    for f in fields(EstimatorParams):
        flag = "--" + f.name.replace("_", "-")
        text = helps[f.name][:1].lower() + helps[f.name][1:]
        help_ = f"{text} (default {getattr(_DEFAULTS, f.name)})".replace("%", "%%")
        if f.name == "variant":
            group.add_argument(flag, choices=VARIANTS, default=None, help=help_)
        else:
            kind = int if f.name == "order" else float
            group.add_argument(flag, type=kind, default=None, metavar="X", help=help_)


def explicit_changes(args: argparse.Namespace) -> dict[str, object]:
    """Only the estimator flags given on the command line, as ``EstimatorParams`` field values."""
    return {
        f.name: getattr(args, f.name)
        for f in fields(EstimatorParams)
        if getattr(args, f.name, None) is not None
    }


def params_from_args(
    args: argparse.Namespace, base: EstimatorParams | None = None
) -> EstimatorParams:
    """The parameters given on the command line over ``base``; ValueError names a bad flag."""
    base = base or _DEFAULTS
    changes = explicit_changes(args)
    try:
        return base.replace(**changes)
    except ValueError as exc:
        name = str(exc).split(":", 1)[0]
        raise ValueError(
            f"--{name.replace('_', '-')}: {str(exc).split(':', 1)[-1].strip()}"
        ) from None
