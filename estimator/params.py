"""Estimator parameters: the paper's settings plus the safeguards of the "robust" variant.

The paper's values (Sec. III-C): ``P(0) = 1e3 I``, ``w(0) = 1``, ``lambda_min = lambda_c = 0.95``,
``rho = 1e3``, ``delta = 1e-4``, ``sigma(0) = 1``, ``n = 2``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

VARIANTS = ("paper", "robust")
#: Upper bounds of the initial state, far above any sensible setting but below trouble. Measured
#: on 10 s of the simulated rig (eq. 31 reference), both variants: P(0) = 1e15 I still loses no
#: sample and 1e20 I starts to (non-finite state, reset); w(0) = 1e6 is forgotten within the
#: 10 s, 1e9 is not; sigma(0) up to 1e20 changes nothing, 1e308 overflows.
P0_MAX = 1e12
W0_MAX = 1e6
SIGMA0_MAX = 1e12
#: the most polynomial terms (phidot^15)
MAX_ORDER = 8
_INF = math.inf
#: The bounds of every numeric parameter, stated once: name -> (low, high, low open); ``high``
#: is closed (``inf``: no upper bound). :class:`EstimatorParams` checks them, the wire's config
#: takes them (``vdamp_dash.wire.bounds.CONFIG_FIELDS``) and the dashboard's sliders stay
#: within them. ``order`` is an integer; ``variant`` is one of :data:`VARIANTS`.
BOUNDS: dict[str, tuple[float, float, bool]] = {
    "order": (1, MAX_ORDER, False),
    "lambda_min": (0.0, 1.0, True),
    "lambda_c": (0.0, 1.0, True),
    "rho": (0.0, _INF, False),
    "delta": (0.0, 0.01, False),
    "p0": (0.0, P0_MAX, True),
    "w0": (-W0_MAX, W0_MAX, False),
    "sigma0": (0.0, SIGMA0_MAX, True),
    "v_hold": (0.0, _INF, False),
    "p_max": (0.0, _INF, True),
    "outlier": (0.0, _INF, False),
    "v_max": (0.0, _INF, True),
    "tau_max": (0.0, _INF, True),
}


@dataclass(frozen=True)
class EstimatorParams:
    """Parameters of :class:`estimator.DampingEstimator`.

    The first sentence of each entry below is the help of its ``vdamp`` flag
    (:mod:`vdamp_dash.estimator_flags`): what the parameter is, its unit and its range.

    Parameters
    ----------
    order : int
        Number n of odd polynomial terms of the torque model, 1 to 8. The terms are
        ``v_j = phidot^(2j-1)`` (eq. 4).
    lambda_min : float
        Lowest variable forgetting factor (eq. 19), dimensionless, in (0, 1].
    lambda_c : float
        Forgetting factor of the error energy sigma (eq. 21), dimensionless, in (0, 1].
    rho : float
        Sensitivity of the variable forgetting factor to the prediction error (eq. 20),
        dimensionless, >= 0.
    delta : float
        Bittanti correction added to the covariance's diagonal (eq. 17), in [0, 0.01].
    p0 : float
        Initial covariance ``P(0) = p0 I`` of the coefficients, in (0, 1e12]. Larger values make
        the first samples move ``w`` further.
    w0 : float
        Initial value of every coefficient, ``w(0) = w0 * 1``; ``w_1`` in N·m·s/rad, in
        [-1e6, 1e6].
    sigma0 : float
        Initial error energy ``sigma(0)`` (eq. 21), in N²·m², in (0, 1e12].
    variant : str
        Algorithm: "paper" (eqs. 11-14 and 17-21 as printed) or "robust" (with safeguards).
        ``"robust"`` (default) is the same algorithm with the safeguards below (see
        :mod:`estimator.rls` for why each exists).
    v_hold : float
        Dead-zone speed in rad/s (robust only): slower samples leave the coefficients unchanged,
        >= 0. Below this speed a sample carries no usable information about the slope of the
        torque-velocity curve (link held, stiction, reversal); ``w`` is left unchanged (the
        covariance recursion goes on, bounded by ``p_max``). The default, 0.15 rad/s, is the
        CompAct's minimum velocity of eq. 27, ``mu_p / (D_d - C_p)``, at ``D_d = 3`` with
        Table I's parameters: below it the passive Coulomb friction exceeds the desired torque
        and the damper cannot produce ``D_d`` anyway.
    p_max : float
        Bound on the covariance's trace (robust only), > 0. Above it the covariance update is
        done without forgetting (``lambda = 1``), which stops covariance wind-up.
    outlier : float
        Error clip, in multiples of the error's running RMS (robust only), >= 0; 0 disables.
        The a-priori error used to update ``w`` and ``sigma`` is clipped to ``outlier`` times its
        running RMS (a Huber-type bound against sensor spikes).
    v_max : float
        Largest plausible speed in rad/s (robust only): a faster sample is rejected, > 0.
        Samples with ``|velocity| > v_max`` are treated like non-finite ones: rejected, the whole
        state (w, P, sigma) left unchanged.
    tau_max : float
        Largest plausible torque in N·m (robust only): a larger one is rejected, > 0.
        Samples with ``|torque| > tau_max`` are treated like non-finite ones: rejected, the whole
        state (w, P, sigma) left unchanged.
    """

    order: int = 2
    lambda_min: float = 0.95
    lambda_c: float = 0.95
    rho: float = 1e3
    delta: float = 1e-4
    p0: float = 1e3
    w0: float = 1.0
    sigma0: float = 1.0
    variant: str = "robust"
    v_hold: float = 0.15
    p_max: float = 1e4
    outlier: float = 8.0
    v_max: float = 1e3
    tau_max: float = 1e4

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "variant":
                if value not in VARIANTS:
                    raise ValueError(f"variant: must be one of {VARIANTS}, got {value!r}")
                continue
            if f.name == "order":
                if isinstance(value, bool) or not isinstance(value, int | float):
                    raise ValueError(f"order: must be an integer, got {value!r}")
                if value != int(value) or value < BOUNDS["order"][0]:
                    raise ValueError(
                        f"order: must be an integer >= {BOUNDS['order'][0]}, got {value!r}"
                    )
                if value > MAX_ORDER:
                    raise ValueError(
                        f"order: at most {MAX_ORDER} terms (phidot^15) are supported, got {value}"
                    )
                object.__setattr__(self, "order", int(value))
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name, (lo, hi, low_open) in BOUNDS.items():
            if name != "order":
                _check(getattr(self, name), lo, hi, name, low_open)

    def replace(self, **changes: Any) -> EstimatorParams:
        """A copy with ``changes`` applied and validated; unknown names raise ValueError."""
        unknown = set(changes) - FIELD_NAMES
        if unknown:
            raise ValueError(f"{sorted(unknown)[0]}: not an EstimatorParams field")
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _check(value: float, lo: float, hi: float, name: str, low_open: bool = False) -> None:
    bad = (value <= lo if low_open else value < lo) or value > hi
    if bad:
        if hi == _INF:
            raise ValueError(f"{name}: must be {'>' if low_open else '>='} {lo:g}, got {value}")
        interval = f"({lo}, {hi}]" if low_open else f"[{lo}, {hi}]"
        raise ValueError(f"{name}: must be in {interval}, got {value}")


FIELD_NAMES: frozenset[str] = frozenset(f.name for f in fields(EstimatorParams))
#: fields whose change needs a fresh state (the size of ``w`` and ``P``)
RESET_FIELDS: frozenset[str] = frozenset({"order"})
