"""Coalescing of the controls' changes (dashboard/coalesce.py), on an injected clock."""

from __future__ import annotations

import pytest

from vdamp_dash.dashboard.coalesce import Coalescer


def test_keystrokes_closer_than_quiet_are_one_send_after_the_last():
    c = Coalescer(quiet=0.3, max_wait=1.0)
    c.change("D_d", 10.0)  # "5"
    c.change("D_d", 10.15)  # "50"
    assert c.next_due() == pytest.approx(10.45)
    assert c.due(10.44) == []
    assert c.due(10.46) == ["D_d"]
    assert c.due(11.0) == [] and c.next_due() is None  # sent once


def test_a_drag_is_sent_every_max_wait_and_its_last_value_once_it_stops():
    c = Coalescer(quiet=0.3, max_wait=1.0)
    sends = []
    t = 0.0
    while t < 2.5:  # a drag reporting a position every 16 ms for 2.5 s
        c.change("amplitude", t)
        sends += [(round(t, 3), k) for k in c.due(t)]
        t += 0.016
    last = t - 0.016
    assert [k for _, k in sends] == ["amplitude", "amplitude"]
    assert sends[0][0] == pytest.approx(1.0, abs=0.02) and sends[1][0] == pytest.approx(
        2.0, abs=0.04
    )
    assert c.due(last + 0.29) == []
    assert c.due(last + 0.31) == ["amplitude"]  # the last value, once the drag stops


def test_keys_are_independent_and_due_in_the_order_first_changed():
    c = Coalescer(quiet=0.3, max_wait=1.0)
    c.change("b", 0.0)
    c.change("a", 0.1)
    c.change("b", 0.2)
    assert c.due(0.39) == []  # a is due at 0.4, b at 0.5
    assert c.pending() == ["b", "a"]
    assert c.due(0.5) == ["b", "a"]
    c.change("a", 1.0)
    c.cancel("a")
    assert c.next_due() is None and c.due(5.0) == []


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"quiet": 0.0}, "quiet"),
        ({"quiet": float("nan")}, "quiet"),
        ({"max_wait": 0.1}, "max_wait"),
    ],
)
def test_coalescer_validates(kwargs, field):
    with pytest.raises(ValueError, match=f"^{field}"):
        Coalescer(**kwargs)


def test_the_defaults_send_a_number_typed_at_human_speed_once():
    """The page reports each keystroke: "0", "0.9", "0.95" typed 0.25 s apart (a slow typist)
    are one send, 0.4 s after the last (docs/dashboard.md, Controls)."""
    c = Coalescer()
    for t in (0.0, 0.25, 0.5):
        c.change("lambda_c", t)
        assert c.due(t + 0.2) == []
    assert c.due(0.89) == [] and c.due(0.91) == ["lambda_c"]
