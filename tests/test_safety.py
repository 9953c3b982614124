"""The sans-IO safety core: limits, the gate (range, lease, owner, rate), the slew limiter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import sim
from vdamp_dash import wire
from vdamp_dash.safety import ReferenceFollower, ReferenceGate, SafetyLimits, start_profiles


def ref(value=3.0, **kw):
    return wire.Reference("constant", {"value": value}, **kw)


def gate(**limits):
    base = dict(max_reference_rate=math.inf, require_lease=False)
    return ReferenceGate(SafetyLimits(**{**base, **limits}), joints=2, now=0.0)


# -- limits ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"damping_range": (5, 5)}, "damping_range: must be lo < hi within [0, 100]"),
        ({"damping_range": (-1, 5)}, "damping_range: must be lo < hi within [0, 100]"),
        ({"damping_range": (0, 101)}, "damping_range: must be lo < hi within [0, 100]"),
        ({"damping_range": "ab"}, "damping_range: must be two numbers"),
        ({"max_slew": 0}, "max_slew: must be a number > 0 (inf: no limit), got 0"),
        ({"max_slew": float("nan")}, "max_slew: must be a number > 0 (inf: no limit)"),
        ({"max_reference_rate": -1}, "max_reference_rate: must be a number > 0 (inf: no"),
        ({"max_lease": math.inf}, "max_lease: must be a finite number > 0"),
        ({"max_lease": 4000}, "max_lease: must be at most 3600"),
        ({"require_lease": 1}, "require_lease: must be True or False"),
    ],
)
def test_bad_limits_are_named(kw, message):
    with pytest.raises(ValueError) as info:
        SafetyLimits(**kw)
    assert str(info.value).startswith(message)


def test_defaults_and_status_form():
    d = SafetyLimits().to_dict()
    assert d == {
        "damping_range": [0.0, 20.0],
        "max_slew": 20.0,
        "max_reference_rate": 20.0,
        "max_lease": 10.0,
        "require_lease": True,
    }
    assert SafetyLimits.wire_only().to_dict()["max_slew"] is None


# -- the gate ----------------------------------------------------------------------------------


def test_a_profile_leaving_the_range_anywhere_is_refused_whole():
    g = gate(damping_range=(1.0, 10.0))
    assert g.decide(0.0, ref(5.0)).accepted
    v = g.decide(0.0, wire.Reference("sine", {"mean": 5, "amplitude": 4.5, "frequency": 0.1}))
    assert not v.accepted
    assert v.reason == (
        "damping: the profile reaches 0.5 N m s/rad, outside this device's range [1, 10] "
        "(--damping-range)"
    )
    assert not g.decide(0.0, wire.Reference("steps", {"values": [2, 11], "period": 1})).accepted
    assert not g.decide(0.0, ref(0.5)).accepted


def test_joint_beyond_the_device():
    v = gate().decide(0.0, ref(joint=2))
    assert not v.accepted and v.reason.startswith("joint: must be in [0, 1] (2 joints), got 2")


def test_lease_required_and_bounded():
    g = gate(require_lease=True, max_lease=5.0)
    assert g.decide(0.0, ref()).reason == "lease_s: required by this device (--require-lease)"
    v = g.decide(0.0, ref(lease_s=6.0))
    assert v.reason == "lease_s: at most 5 s on this device (--max-lease), got 6"
    assert g.decide(0.0, ref(lease_s=5.0)).accepted
    assert g.lease_left(1.0) == pytest.approx(4.0)


def test_one_owner_at_a_time_renewals_and_take():
    g = gate()
    assert g.decide(0.0, ref(lease_s=2.0, owner="a")).accepted
    refused = g.decide(1.0, ref(lease_s=2.0, owner="b"))
    assert not refused.accepted
    assert refused.reason == (
        "owner: control is held by 'a' for another 1.0 s (send \"take\": true to take it)"
    )
    assert not g.decide(1.0, ref()).accepted  # an anonymous one too
    assert g.decide(1.5, ref(lease_s=2.0, owner="a")).accepted  # renewed: until 3.5
    assert not g.expire(3.4) and g.owner == "a"
    v = g.decide(3.0, ref(lease_s=1.0, owner="b", take=True))
    assert v.accepted and v.taken_from == "'a'" and g.owner == "b"
    assert not g.decide(3.1, ref(lease_s=1.0, owner="a")).accepted
    assert g.expire(4.0) and not g.expire(4.1)  # once
    assert g.owner is None and g.lease_left(4.1) is None
    assert g.decide(4.2, ref(owner="c")).accepted  # nobody holds it now


def test_a_lease_that_ran_out_lets_another_owner_in_without_take():
    g = gate()
    assert g.decide(0.0, ref(lease_s=1.0, owner="a")).accepted
    v = g.decide(1.0, ref(lease_s=1.0, owner="b"))
    assert v.accepted and v.taken_from is None
    assert g.expire(1.0)  # the end of a's lease is still reported (back to the start first)
    assert not g.expire(1.5) and g.owner == "b"


def test_the_end_of_a_lease_is_reported_even_when_a_refused_reference_saw_it_first():
    g = gate(max_reference_rate=1.0)
    assert g.decide(0.0, ref(lease_s=0.2, owner="a")).accepted
    v = g.decide(0.5, ref(owner="a"))  # past a's lease, refused by the rate
    assert not v.accepted and v.reason.startswith("rate: ")
    assert g.expire(0.6) and g.owner is None


def test_refused_references_change_nothing():
    g = gate(max_reference_rate=2.0)
    assert g.decide(0.0, ref(lease_s=1.0, owner="a")).accepted
    for bad in (ref(50.0, lease_s=1.0, owner="a"), ref(lease_s=1.0, owner="b"), ref(joint=9)):
        assert not g.decide(0.5, bad).accepted
    assert g.owner == "a" and g.lease_until == 1.0
    assert g.decide(0.5, ref(lease_s=1.0, owner="a")).accepted  # the budget was not spent


def test_rate_limit_is_a_token_bucket_of_one_second():
    g = gate(max_reference_rate=10.0)
    t = np.linspace(0.0, 1.0, 500, endpoint=False)
    accepted = sum(g.decide(float(now), ref()).accepted for now in t)
    assert 10 <= accepted <= 21  # the full bucket, then 10 per second
    refused = g.decide(1.0, ref())
    assert refused.reason == (
        "rate: more than 10 references per second from an anonymous sender (--max-reference-rate)"
    )
    assert g.decide(1.2, ref()).accepted  # refilled: the next one after the flood passes


def test_a_flood_spends_only_its_own_senders_budget():
    g = gate(max_reference_rate=10.0)
    for k in range(1000):  # a flood of 1000 a second, anonymous and from "junk"
        g.decide(k / 1000, ref())
        g.decide(k / 1000, ref(owner="junk"))
    assert not g.decide(1.0, ref()).accepted and not g.decide(1.0, ref(owner="junk")).accepted
    assert g.decide(1.0, ref(owner="operator")).accepted  # in the midst of the flood


def test_at_most_max_senders_budgets_at_once():
    from vdamp_dash.safety import MAX_SENDERS

    g = gate(max_reference_rate=1.0)
    for i in range(MAX_SENDERS):  # each spends its one token: busy
        assert g.decide(0.0, ref(owner=f"s{i}")).accepted
    v = g.decide(0.0, ref(owner="one-more"))
    assert v.reason == f"rate: more than {MAX_SENDERS} senders at once"
    assert g.decide(1.0, ref(owner="one-more")).accepted  # the idle ones were forgotten


# -- the slew limiter --------------------------------------------------------------------------


def test_slew_limit_turns_a_step_into_a_ramp():
    target = np.full((10, 2), 1.0)
    out = sim.slew_limit([0.0, 0.95], target, 0.25)
    np.testing.assert_allclose(out[:5, 0], [0.25, 0.5, 0.75, 1.0, 1.0])
    np.testing.assert_array_equal(out[:, 1], 1.0)
    np.testing.assert_array_equal(sim.slew_limit([0.0], np.ones((3, 1)), math.inf), 1.0)


@given(
    st.lists(st.floats(0, 100), min_size=1, max_size=50),
    st.floats(0, 100),
    st.floats(0.0, 10.0),
)
def test_slew_limit_against_a_plain_loop(values, start, step):
    target = np.array(values)[:, None]
    out = sim.slew_limit([start], target, step)
    d, want = start, []
    for r in values:
        d = r if abs(r - d) <= step else d + math.copysign(step, r - d)
        want.append(d)
    np.testing.assert_array_equal(out[:, 0], want)
    assert np.all(np.abs(np.diff(np.concatenate([[start], out[:, 0]]))) <= step + 1e-9)


def test_follower_on_the_devices_clock():
    f = ReferenceFollower(2, start_profiles(None, 2, SafetyLimits()), max_slew=10.0, now=0.0)
    np.testing.assert_array_equal(f.value(0.0), [3.0, 3.0])
    np.testing.assert_array_equal(f.value(1.0), [3.0, 3.0])  # (one call per control step)
    f.set(1.0, sim.profile_from_dict({"profile": "constant", "value": 8.0, "joint": 1}))
    np.testing.assert_allclose(f.value(1.2), [3.0, 5.0])
    np.testing.assert_allclose(f.value(1.4), [3.0, 7.0])
    np.testing.assert_allclose(f.value(2.0), [3.0, 8.0])


def test_start_profiles_are_checked_against_the_limits():
    lim = SafetyLimits(damping_range=(0, 5))
    assert start_profiles({"profile": "constant", "value": 4}, 1, lim)[0].bounds() == (4, 4)
    with pytest.raises(ValueError, match=r"^start_profile: damping: the profile reaches 6"):
        start_profiles(ref(6.0), 1, lim)
    with pytest.raises(ValueError, match=r"^start_profile: joint: must be in \[0, 0\]"):
        start_profiles(ref(joint=1), 1, lim)
