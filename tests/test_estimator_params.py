"""EstimatorParams: the paper's defaults and validation that names the field."""

import math

import pytest

from estimator import EstimatorParams


def test_paper_defaults():
    p = EstimatorParams()
    # the paper's n = 2 is order=2; the default is 1 since issue 21 (estimator/rls.py)
    assert p.order == 1
    assert (p.lambda_min, p.lambda_c, p.rho, p.delta) == (0.95, 0.95, 1e3, 1e-4)
    assert (p.p0, p.w0, p.sigma0, p.variant) == (1e3, 1.0, 1.0, "robust")


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("lambda_min", 0.0),
        ("lambda_min", 1.01),
        ("lambda_c", -0.1),
        ("delta", 0.02),
        ("delta", -1e-9),
        ("order", 0),
        ("order", 1.5),
        ("order", True),
        ("p0", 0.0),
        ("sigma0", -1.0),
        ("rho", -1.0),
        ("rho", math.nan),
        ("w0", math.inf),
        ("variant", "fast"),
        ("p0", "big"),
        # initial states that stop the estimator (it diverges and resets to them again)
        ("p0", 1e13),
        ("w0", -2e6),
        ("sigma0", 1e308),
    ],
)
def test_invalid_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        EstimatorParams(**{field: value})


def test_boundaries_are_accepted():
    EstimatorParams(lambda_min=1.0, lambda_c=1.0, delta=0.0)
    EstimatorParams(delta=0.01, order=1, variant="paper")
    EstimatorParams(p0=1e12, w0=-1e6, sigma0=1e12)


def test_replace_validates_and_rejects_unknown_fields():
    p = EstimatorParams()
    assert p.replace(rho=10).rho == 10.0
    with pytest.raises(ValueError, match="bogus"):
        p.replace(bogus=1)
    with pytest.raises(ValueError, match="delta"):
        p.replace(delta=1)
    assert EstimatorParams(**p.to_dict()) == p
