"""Faults the simulated rig (:mod:`sim`) must survive: live changes faster than they take
effect."""

from __future__ import annotations

import numpy as np

import sim
from sim.rig import MAX_BLENDS, ExcitationBusy


def test_excitation_changes_faster_than_their_blend_are_bounded_not_nested_for_ever():
    # Each change cross-fades from the motion before it, itself maybe a cross-fade still in
    # progress: a change per sample with blend 60 s nested a Blend per sample, each evaluation
    # recursing through all of them (500 changes took 12 s here), until Python's recursion limit
    # ended the rig with RecursionError at the 990th.
    rig = sim.Rig(None, 1, 0, 1000.0, {"blend": 60.0})
    rig.run(10)
    applied = busy = 0
    for k in range(1200):
        try:
            rig.set_excitation({"blend": 60.0, "amplitude": 0.3 + 0.001 * (k % 100)})
            applied += 1
        except ExcitationBusy as exc:
            assert str(exc).startswith("excitation: ")
            busy += 1
        s = rig.step()
        assert np.isfinite(s.position).all() and np.isfinite(s.velocity).all()
    print(f"{applied} applied, {busy} refused as busy")
    assert applied == MAX_BLENDS and busy == 1200 - MAX_BLENDS
    assert isinstance(ExcitationBusy("x"), ValueError)  # a refusal, as for an invalid change


def test_a_busy_rig_takes_changes_again_once_the_oldest_blend_is_over():
    rig = sim.Rig(None, 1, 0, 100.0)  # blend 0.5 s: 50 samples
    for k in range(MAX_BLENDS):
        rig.set_excitation({"amplitude": 0.3 + 0.01 * k})
        rig.step()
    try:
        rig.set_excitation({"amplitude": 0.9})
        raise AssertionError("a change beyond MAX_BLENDS was taken")
    except ExcitationBusy:
        pass
    rig.run(60)  # the oldest blends are over
    rig.set_excitation({"amplitude": 0.9})
    assert rig.excitation.amplitude == 0.9
    # the same samples as a rig given the same changes at the same samples
    again = sim.Rig(None, 1, 0, 100.0)
    for k in range(MAX_BLENDS):
        again.set_excitation({"amplitude": 0.3 + 0.01 * k})
        again.step()
    again.run(60)
    again.set_excitation({"amplitude": 0.9})
    np.testing.assert_array_equal(rig.run(100).position, again.run(100).position)
