"""Damping reference profiles: formulas, eq. 31, validation naming the field, JSON round trips."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.profiles import D_MAX, Constant, Eq31, Ramp, Sine, Steps, as_profile, profile_from_dict


def test_constant():
    p = profile_from_dict({"profile": "constant", "value": 3.0})
    assert isinstance(p, Constant)
    assert p.level == 3.0
    np.testing.assert_array_equal(p.value(np.array([0.0, 1.0, 1e4])), [3.0, 3.0, 3.0])


def test_eq31_defaults_are_the_paper():
    p = profile_from_dict({"profile": "eq31"})
    assert (p.a0, p.a1, p.f1, p.a2, p.f2) == (1.0, 1.4, 0.05, 1.7, 0.1)
    # D(t) = 1 + 1.4 sin^2(0.05 pi t) + 1.7 sin^2(0.1 pi t)
    t = np.array([0.0, 5.0, 10.0, 20.0, 2.5])
    expected = [
        1.0,  # both sines 0
        1.0 + 1.4 * 0.5 + 1.7 * 1.0,  # sin^2(pi/4) = 1/2, sin^2(pi/2) = 1
        1.0 + 1.4 * 1.0 + 0.0,  # sin^2(pi/2), sin^2(pi)
        1.0,  # sin^2(pi), sin^2(2 pi)
        1.0 + 1.4 * math.sin(0.125 * math.pi) ** 2 + 1.7 * 0.5,
    ]
    np.testing.assert_allclose(p.value(t), expected, rtol=0, atol=1e-12)
    assert p.bounds() == (1.0, 4.1)


def test_eq31_custom_keys():
    p = profile_from_dict({"profile": "eq31", "a0": 2.0, "a2": 0.0})
    assert (p.a0, p.a1, p.a2) == (2.0, 1.4, 0.0)
    assert p.value(10.0) == pytest.approx(2.0 + 1.4)


def test_steps_cyclic():
    p = profile_from_dict({"profile": "steps", "values": [2.0, 4.0, 3.0], "period": 5.0})
    t = np.array([0.0, 4.999, 5.0, 9.9, 10.0, 14.99, 15.0, 36.0])
    np.testing.assert_array_equal(p.value(t), [2, 2, 4, 4, 3, 3, 2, 4])
    assert p.values == (2.0, 4.0, 3.0)


def test_sine():
    p = profile_from_dict({"profile": "sine", "mean": 3.0, "amplitude": 1.0, "frequency": 0.1})
    t = np.array([0.0, 2.5, 5.0, 7.5])
    np.testing.assert_allclose(p.value(t), [3.0, 4.0, 3.0, 2.0], atol=1e-12)


def test_ramp_then_hold():
    p = profile_from_dict({"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 30.0})
    t = np.array([0.0, 15.0, 30.0, 100.0])
    np.testing.assert_allclose(p.value(t), [1.0, 3.0, 5.0, 5.0], atol=1e-12)
    down = Ramp(start=5.0, end=1.0, duration=4.0)
    assert down.value(1.0) == pytest.approx(4.0)


def test_value_is_vectorised_and_keeps_shape():
    for p in (Constant(2.0), Eq31(), Steps((1.0, 2.0), 1.0), Sine(3.0, 1.0, 0.1), Ramp(1, 2, 3)):
        t = np.linspace(0, 10, 12).reshape(3, 4)
        assert p.value(t).shape == (3, 4)
        assert p.value(t).dtype == np.float64
        assert np.shape(p.value(1.0)) == ()


@pytest.mark.parametrize(
    ("d", "field"),
    [
        ({"profile": "nope"}, "profile"),
        ({"value": 3.0}, "profile"),
        ({"profile": "constant"}, "value"),
        ({"profile": "constant", "value": 3.0, "extra": 1}, "extra"),
        ({"profile": "constant", "value": "3"}, "value"),
        ({"profile": "constant", "value": True}, "value"),
        ({"profile": "constant", "value": None}, "value"),
        ({"profile": "constant", "value": float("nan")}, "value"),
        ({"profile": "constant", "value": float("inf")}, "value"),
        ({"profile": "constant", "value": -0.1}, "value"),
        ({"profile": "constant", "value": 100.5}, "value"),
        ({"profile": "eq31", "a1": -2.0}, "a1"),
        ({"profile": "eq31", "a0": -1.0, "a1": 0.5}, "a0"),
        ({"profile": "eq31", "a0": 99.0}, "a0, a1, a2"),
        ({"profile": "eq31", "a0": 99.0, "a1": -1.0}, "a0, a2"),
        ({"profile": "eq31", "f2": -0.1}, "f2"),
        ({"profile": "eq31", "f1": "x"}, "f1"),
        ({"profile": "steps", "values": [1.0, 2.0]}, "period"),
        ({"profile": "steps", "period": 1.0}, "values"),
        ({"profile": "steps", "values": [1.0, -2.0, 3.0], "period": 1.0}, "values[1]"),
        ({"profile": "steps", "values": [1.0, "a"], "period": 1.0}, "values[1]"),
        ({"profile": "steps", "values": [], "period": 1.0}, "values"),
        ({"profile": "steps", "values": 3.0, "period": 1.0}, "values"),
        ({"profile": "steps", "values": [1.0], "period": 0.0}, "period"),
        ({"profile": "sine", "mean": 3.0, "amplitude": 4.0, "frequency": 0.1}, "amplitude"),
        ({"profile": "sine", "mean": -1.0, "amplitude": 0.5, "frequency": 0.1}, "mean"),
        ({"profile": "sine", "mean": 3.0, "amplitude": 1.0}, "frequency"),
        ({"profile": "ramp", "start": -1.0, "end": 5.0, "duration": 3.0}, "start"),
        ({"profile": "ramp", "start": 1.0, "end": 500.0, "duration": 3.0}, "end"),
        ({"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 0.0}, "duration"),
        ({"profile": "constant", "value": 3.0, "joint": -1}, "joint"),
        ({"profile": "constant", "value": 3.0, "joint": 1.5}, "joint"),
        ({"profile": "constant", "value": 3.0, "joint": True}, "joint"),
        # the wire's bounds (one rule set: vdamp_dash.wire validates with these definitions)
        ({"profile": "sine", "mean": 3.0, "amplitude": 1.0, "frequency": 1e4}, "frequency"),
        ({"profile": "eq31", "f1": 501.0}, "f1"),
        ({"profile": "eq31", "a0": 50.0, "a1": 101.0, "a2": -60.0}, "a1"),
        ({"profile": "steps", "values": [1.0] * 1001, "period": 1.0}, "values"),
        ({"profile": "steps", "values": [1.0], "period": 2e6}, "period"),
        ({"profile": "ramp", "start": 1.0, "end": 5.0, "duration": 1e7}, "duration"),
    ],
)
def test_validation_names_the_field(d, field):
    with pytest.raises(ValueError) as info:
        profile_from_dict(d)
    assert str(info.value).startswith(field), str(info.value)


def test_not_a_dict():
    with pytest.raises(ValueError, match="^profile"):
        profile_from_dict([("profile", "constant")])  # type: ignore[arg-type]


def test_negative_amplitude_sine_is_valid_when_in_range():
    p = profile_from_dict({"profile": "sine", "mean": 3.0, "amplitude": -1.0, "frequency": 0.1})
    assert p.value(2.5) == pytest.approx(2.0)
    assert p.bounds() == (2.0, 4.0)


def test_zero_frequency_makes_the_oscillating_terms_vanish():
    # sin^2(0) = 0 and sin(0) = 0: a negative a1 or a big amplitude never shows
    assert Eq31(a1=-5.0, f1=0.0).bounds() == (1.0, 2.7)
    assert Sine(3.0, 10.0, 0.0).bounds() == (3.0, 3.0)


def test_joint_round_trip_and_as_profile():
    d = {"profile": "constant", "value": 3.0, "joint": 2}
    p = profile_from_dict(d)
    assert p.joint == 2
    assert p.to_dict() == d
    assert "joint" not in Constant(3.0).to_dict()
    assert as_profile(p) is p
    assert as_profile(d) == p


# ---------------------------------------------------------------- properties

DAMPING = st.floats(0.0, D_MAX, allow_nan=False)
FREQ = st.floats(0.0, 10.0, allow_nan=False)
POS = st.floats(1e-3, 1e3, allow_nan=False)
JOINT = st.none() | st.integers(0, 16)


@st.composite
def profile_dicts(draw):
    kind = draw(st.sampled_from(["constant", "eq31", "steps", "sine", "ramp"]))
    if kind == "constant":
        d = {"value": draw(DAMPING)}
    elif kind == "eq31":
        a0 = draw(st.floats(0.0, 30.0))
        d = {"a0": a0, "a1": draw(st.floats(0.0, 30.0)), "f1": draw(FREQ)}
        d |= {"a2": draw(st.floats(0.0, 30.0)), "f2": draw(FREQ)}
        d = {k: v for k, v in d.items() if draw(st.booleans())}  # every key optional
    elif kind == "steps":
        d = {"values": draw(st.lists(DAMPING, min_size=1, max_size=8)), "period": draw(POS)}
    elif kind == "sine":
        mean = draw(st.floats(0.0, D_MAX))
        amp = draw(st.floats(-1.0, 1.0)) * min(mean, D_MAX - mean)
        d = {"mean": mean, "amplitude": amp, "frequency": draw(FREQ)}
    else:
        d = {"start": draw(DAMPING), "end": draw(DAMPING), "duration": draw(POS)}
    joint = draw(JOINT)
    if joint is not None:
        d["joint"] = joint
    return {"profile": kind, **d}


@settings(max_examples=300, deadline=None)
@given(profile_dicts())
def test_property_round_trip(d):
    p = profile_from_dict(d)
    out = p.to_dict()
    for key, value in d.items():
        assert out[key] == value
    assert profile_from_dict(out) == p
    assert profile_from_dict(json.loads(json.dumps(out))) == p


@settings(max_examples=200, deadline=None)
@given(profile_dicts(), st.lists(st.floats(0.0, 1e4), min_size=1, max_size=50))
def test_property_values_stay_within_bounds(d, ts):
    p = profile_from_dict(d)
    lo, hi = p.bounds()
    assert 0.0 <= lo <= hi <= D_MAX
    v = p.value(np.array(ts))
    assert np.all(np.isfinite(v))
    assert np.all(v >= lo - 1e-9) and np.all(v <= hi + 1e-9)
