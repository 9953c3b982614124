"""The damping estimator core: pure numpy (and numba), no I/O.

- :class:`EstimatorParams`, :class:`DampingEstimator`, :class:`Estimate`: the RLS estimator with
  directional and variable forgetting (eqs. 11-14, 17-21) and the damping of eq. 5.
- :func:`identify_friction`: batch least squares of the friction model (eqs. 10, 23, 28-29).
- :func:`nrmse`: eq. 30.
"""

from typing import Any

from estimator.friction import FrictionFit, identify_friction
from estimator.metrics import damping_error_stats, nrmse
from estimator.params import FIELD_NAMES, VARIANTS, EstimatorParams

#: imported on first use: the RLS kernel imports numba (seconds), which a process that only
#: needs the parameters (the wire, the dashboard) should not pay
_LAZY = {
    "DampingEstimator": "estimator.rls",
    "Estimate": "estimator.rls",
    "EstimatorState": "estimator.rls",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'estimator' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "FIELD_NAMES",
    "VARIANTS",
    "DampingEstimator",
    "Estimate",
    "EstimatorState",
    "EstimatorParams",
    "FrictionFit",
    "damping_error_stats",
    "identify_friction",
    "nrmse",
]
