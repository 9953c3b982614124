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


@dataclass(frozen=True)
class EstimatorParams:
    """Parameters of :class:`estimator.DampingEstimator`.

    Parameters
    ----------
    order : int
        ``n``, the number of odd polynomial terms ``v_j = phidot^(2j-1)`` (eq. 4).
    lambda_min : float
        Minimum of the variable forgetting factor (eq. 19), in (0, 1].
    lambda_c : float
        Constant forgetting factor of the error energy ``sigma`` (eq. 21), in (0, 1].
    rho : float
        Design parameter of the variable forgetting factor (eq. 20), >= 0.
    delta : float
        Correction factor of the Bittanti covariance update (eq. 17), in [0, 0.01].
    p0 : float
        Initial covariance ``P(0) = p0 I``, in (0, 1e12].
    w0 : float
        Initial value of every coefficient, ``w(0) = w0 * 1``, in [-1e6, 1e6].
    sigma0 : float
        Initial error energy ``sigma(0)``, in (0, 1e12].
    variant : str
        ``"paper"``: eqs. 11-14 and 17-21 as printed. ``"robust"`` (default): the same algorithm with
        the safeguards below (see :mod:`estimator.rls` for why each exists).
    v_hold : float
        robust only: below this speed (rad/s) a sample carries no usable information about the
        slope of the torque-velocity curve (link held, stiction, reversal); ``w`` is left
        unchanged (the covariance recursion goes on, bounded by ``p_max``). >= 0. The default,
        0.15 rad/s, is the CompAct's minimum velocity of eq. 27, ``mu_p / (D_d - C_p)``, at
        ``D_d = 3`` with Table I's parameters: below it the passive Coulomb friction exceeds the
        desired torque and the damper cannot produce ``D_d`` anyway. (Issue 21 measured 0.06, just
        above what one encoder count reports through the differentiator: the torque NRMSE falls
        by about 0.1-0.2 points, the damping above 0.3 rad/s is unchanged, but with ``order = 1``
        the damping shown while the link reverses is then the chord of the Coulomb plateau, up to
        3.4 times the reference: 0.15 was kept.)
    p_max : float
        robust only: bound on ``trace(P)``; above it the covariance update is done without forgetting
        (``lambda = 1``), which stops covariance wind-up. > 0.
    outlier : float
        robust only: the a-priori error used to update ``w`` and ``sigma`` is clipped to
        ``outlier`` times its running RMS (a Huber-type bound against sensor spikes); 0 disables.
    v_max, tau_max : float
        robust only: samples with ``|velocity| > v_max`` or ``|torque| > tau_max`` are treated like
        non-finite ones: rejected, the whole state (w, P, sigma) left unchanged.
    band_offset : float
        robust only: weight ``k`` of the model-error term of ``damping_std``,
        ``k |e vb - a / vb|`` with ``vb = max(|v|, band_v_min)``, ``a`` and ``e`` the offset and
        curvature of the rendered characteristic that the band monitor tracks
        (:mod:`estimator.rls`, "Uncertainty"); >= 0, 0 leaves it out.
    band_floor : float
        robust only: relative floor of ``damping_std``, a fraction of the damping, in [0, 1].
    band_v_min : float
        robust only: the band monitor learns from samples above this speed (rad/s), > 0.
    """

    order: int = 1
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
    band_offset: float = 2.0
    band_floor: float = 0.01
    band_v_min: float = 0.3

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
                if value != int(value) or value < 1:
                    raise ValueError(f"order: must be an integer >= 1, got {value!r}")
                if value > 8:
                    raise ValueError(
                        f"order: at most 8 terms (phidot^15) are supported, got {value}"
                    )
                object.__setattr__(self, "order", int(value))
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"{f.name}: must be a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        _check(self.lambda_min, 0.0, 1.0, "lambda_min", low_open=True)
        _check(self.lambda_c, 0.0, 1.0, "lambda_c", low_open=True)
        _check(self.delta, 0.0, 0.01, "delta")
        if self.rho < 0:
            raise ValueError(f"rho: must be >= 0, got {self.rho}")
        _check(self.p0, 0.0, P0_MAX, "p0", low_open=True)
        _check(self.w0, -W0_MAX, W0_MAX, "w0")
        _check(self.sigma0, 0.0, SIGMA0_MAX, "sigma0", low_open=True)
        if self.v_hold < 0:
            raise ValueError(f"v_hold: must be >= 0, got {self.v_hold}")
        if self.p_max <= 0:
            raise ValueError(f"p_max: must be > 0, got {self.p_max}")
        if self.outlier < 0:
            raise ValueError(f"outlier: must be >= 0, got {self.outlier}")
        if self.v_max <= 0:
            raise ValueError(f"v_max: must be > 0, got {self.v_max}")
        if self.tau_max <= 0:
            raise ValueError(f"tau_max: must be > 0, got {self.tau_max}")
        if self.band_offset < 0:
            raise ValueError(f"band_offset: must be >= 0, got {self.band_offset}")
        _check(self.band_floor, 0.0, 1.0, "band_floor")
        if self.band_v_min <= 0:
            raise ValueError(f"band_v_min: must be > 0, got {self.band_v_min}")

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
        interval = f"({lo}, {hi}]" if low_open else f"[{lo}, {hi}]"
        raise ValueError(f"{name}: must be in {interval}, got {value}")


FIELD_NAMES: frozenset[str] = frozenset(f.name for f in fields(EstimatorParams))
#: fields whose change needs a fresh state (the size of ``w`` and ``P``)
RESET_FIELDS: frozenset[str] = frozenset({"order"})
