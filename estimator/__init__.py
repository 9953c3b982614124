"""The damping estimator core: pure numpy (and numba), no I/O.

- :class:`EstimatorParams`, :class:`DampingEstimator`, :class:`Estimate`: the RLS estimator with
  directional and variable forgetting (eqs. 11-14, 17-21) and the damping of eq. 5.
- :func:`identify_friction`: batch least squares of the friction model (eqs. 10, 23, 28-29).
- :func:`nrmse`: eq. 30.
"""

from estimator.friction import FrictionFit, identify_friction
from estimator.metrics import damping_error_stats, nrmse
from estimator.params import FIELD_NAMES, VARIANTS, EstimatorParams
from estimator.rls import DampingEstimator, Estimate, EstimatorState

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
