"""Command-line flags for every :class:`estimator.EstimatorParams` field.

``--lambda-min 0.95``, ``--order 3``, ``--variant paper``, ... generated from the dataclass, so a
new parameter is a new flag with no change here. Used by ``vdamp estimate``, ``vdamp estimator``
and the benchmarks.
"""

from __future__ import annotations

import argparse
from dataclasses import fields

from estimator import VARIANTS, EstimatorParams

_DEFAULTS = EstimatorParams()


def add_estimator_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("estimator parameters (EstimatorParams; paper's defaults)")
    for f in fields(EstimatorParams):
        flag = "--" + f.name.replace("_", "-")
        default = getattr(_DEFAULTS, f.name)
        if f.name == "variant":
            group.add_argument(flag, choices=VARIANTS, default=None, help=f"default {default}")
        else:
            kind = int if f.name == "order" else float
            group.add_argument(
                flag, type=kind, default=None, metavar="X", help=f"default {default}"
            )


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
