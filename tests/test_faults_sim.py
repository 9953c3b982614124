"""Faults ``vdamp sim`` must survive: floods of live changes (references, excitations), a stop
during such a flood. The simulator runs as a subprocess connected to a hub session of the test,
which publishes what a broken or hostile dashboard would."""

from __future__ import annotations

import time

import pytest

from tests.test_services_util import (
    STOP_BOUND,
    Vdamp,
    Watch,
    assert_stopped_cleanly,
    flooding,
    frozen,
    hub,
    wait_subscribed,
)
from vdamp_dash import wire

pytestmark = pytest.mark.slow


def _flood(changes, *args, seconds=2.0):
    """Run ``vdamp sim`` 1 kHz, flood it with ``changes`` (key, payload) in turn, count the
    samples published during ``seconds`` of flood, stop it with SIGTERM during the flood.
    Returns (changes sent, samples during the flood, seconds to stop, returncode, stderr)."""
    with hub() as (h, ep):
        sim = Vdamp(ep, "sim", "--device", "flt9", "--rate", "1000", *args)
        try:
            samples = Watch(h, wire.sample_key("flt9"))
            wait_subscribed(h, "vdamp/flt9/sim/excitation")
            wait_subscribed(h, wire.reference_key("flt9"))
            samples.wait_for(lambda m: True, what="a first sample")
            with flooding(lambda k: h.put(*changes[k % len(changes)])) as sent:
                time.sleep(0.5)
                n0 = len(samples.messages)
                time.sleep(seconds)
                during = len(samples.messages) - n0
                took = sim.terminate()  # while the flood goes on
            stderr = sim.stderr()
        finally:
            sim.terminate()
    print(
        f"{sent[0]} changes sent; {during} samples in {seconds} s of flood; stopped in {took:.2f} s"
    )
    return sent[0], during, took, sim.proc.returncode, stderr


def test_a_flood_of_references_neither_stalls_the_samples_nor_the_stop():
    # The simulator applied waiting changes until none was left before publishing the next
    # sample: references arriving as fast as it applied them kept it there, publishing nothing
    # (0 samples in 2 s here) and deaf to SIGTERM (killed after 10 s).
    changes = [
        (wire.reference_key("flt9"), b'{"profile":"constant","value":4}'),
        (wire.reference_key("flt9"), b'{"profile":"constant","value":5}'),
    ]
    _, during, took, rc, stderr = _flood(changes, "--log-level", "warning")
    assert_stopped_cleanly("sim", rc, stderr, took)
    assert during >= 200, f"{during} samples in 2 s at 1 kHz during the flood"


def test_a_flood_of_refused_changes_is_logged_without_flooding():
    # Each refused excitation (and each reference the rig refused) was logged on a line of its
    # own: 32,804 lines in 3 s of flood here.
    changes = [
        ("vdamp/flt9/sim/excitation", b'{"amplitude":"big"}'),
        ("vdamp/flt9/sim/excitation", b'{"nope":1}'),
        ("vdamp/flt9/sim/excitation", b"[]"),
    ]
    _, during, took, rc, stderr = _flood(changes, "--log-level", "warning")
    lines = stderr.splitlines()
    print(len(lines), "lines:", *lines[:12], sep="\n")
    assert rc == 0, stderr
    assert "excitation refused: " in stderr
    assert len(lines) <= 10, f"{len(lines)} lines logged"
    assert took < STOP_BOUND, f"vdamp sim took {took:.2f} s to stop"


def test_a_flood_of_excitation_changes_within_the_blend_time_ends_on_the_last_one():
    # A change per sample, each blending in over 2 s: the rig nested a cross-fade per change
    # still blending in (an evaluation through all of them: quadratic cost, then Python's
    # recursion limit, RecursionError), and each waiting change was a new hand motion of its own
    # (~1 ms each): the simulator fell seconds behind (about 1,000 of 4,000 samples published,
    # the rest skipped as dropped).
    with hub() as (h, ep):
        sim = Vdamp(ep, "sim", "--device", "flt10", "--blend", "2", "--log-level", "warning")
        try:
            statuses = Watch(h, wire.status_key("flt10"))
            samples = Watch(h, wire.sample_key("flt10"))
            wait_subscribed(h, "vdamp/flt10/sim/excitation")
            samples.wait_for(lambda m: True, what="a first sample")
            key = "vdamp/flt10/sim/excitation"
            n0 = len(samples.messages)
            statuses.wait_for(lambda m: isinstance(m, wire.Status), what="a status")
            before = [m for m in statuses.messages if isinstance(m, wire.Status)][-1]
            t0 = time.monotonic()
            k = 0
            while time.monotonic() - t0 < 3.0:
                h.put(key, b'{"amplitude":%.3f}' % (0.2 + 0.001 * (k % 500)))
                k += 1
                time.sleep(0.0002)
            h.put(key, b'{"amplitude":0.777}')
            during = len(samples.messages) - n0
            last = statuses.wait_for(
                lambda m: (
                    isinstance(m, wire.Status)
                    and m.extra.get("excitation", {}).get("amplitude") == 0.777
                ),
                what="the last change applied",
            )
            assert sim.running(), sim.stderr()
            took = sim.terminate()
            stderr = sim.stderr()
        finally:
            sim.terminate()
    c = last.counts
    print(
        f"{k + 1} changes sent; {during} samples in 3 s; counts {dict(c)}; stopped in {took:.2f} s"
    )
    assert_stopped_cleanly("sim", sim.proc.returncode, stderr, took)
    # what the simulator published, by its own counts (it publishes with DROP, so a hub as busy
    # as this test's, flooding, may not take every sample: those are the network's losses, not
    # the simulator falling behind); the bug published about a quarter, skipping the rest
    span = (last.stamp_ns - before.stamp_ns) / 1e9
    published = c["published"] - before.counts["published"]
    assert published >= 2 / 3 * 1000 * span, f"{published} samples published in {span:.1f} s"
    assert during > 0
    assert c["excitations"] + c["excitations_merged"] == k + 1, c  # none lost


def test_a_simulator_far_behind_its_rate_stops_at_once():
    # At 100 kHz and 256 joints the loop falls more than a second behind and skips ahead; the
    # rig computes the samples it skips (hundreds of thousands here) in one call, seconds during
    # which SIGTERM went unseen (6 to 9 s to stop).
    with hub() as (h, ep):
        args = ("--device", "flt14", "--rate", "100000", "--joints", "256")
        sim = Vdamp(ep, "sim", *args, "--log-level", "warning")
        try:
            statuses = Watch(h, wire.status_key("flt14"))
            statuses.wait_for(
                lambda m: isinstance(m, wire.Status) and m.uptime_s > 3.0,
                what="a status after 3 s",
            )
            time.sleep(1.0)
            took = sim.terminate()
            stderr = sim.stderr()
        finally:
            sim.terminate()
    print(f"stopped in {took:.2f} s")
    assert_stopped_cleanly("sim", sim.proc.returncode, stderr, took)


def test_a_refused_change_naming_a_field_that_is_not_valid_unicode_does_not_silence_the_status():
    # As for the estimator's configs: the refusal's reason, holding the lone surrogate of a JSON
    # "\ud800" escape, became last_error, and no status of the simulator could be encoded again.
    from tests.test_services_util import peer, status_of
    from vdamp_dash.sim_service import SimService, excitation_key

    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, wire.status_key("flt15"))
        with SimService(s, "flt15", rate=200.0, status_period=0.2):
            wait_subscribed(h, excitation_key("flt15"))
            wait_subscribed(h, wire.reference_key("flt15"))
            statuses.wait_for(status_of("sim"), what="the first status")
            h.put(excitation_key("flt15"), b'{"\\ud800": 1}')
            h.put(wire.reference_key("flt15"), b'{"profile": "constant", "value": 3, "\\udfff": 1}')
            st = statuses.wait_for(
                status_of("sim", excitations_rejected=1, references_rejected=1),
                what="a status after the refusals",
            )
            print("last_error:", st.last_error)
            assert "\\ud" in st.last_error
            n = len(statuses.messages)
            statuses.wait_for(lambda m: len(statuses.messages) > n + 1, what="later statuses")


def test_a_frozen_peer_does_not_hold_the_stop():
    # Zenoh's close says goodbye to every peer over its link and waits for it: to a process
    # stopped with SIGSTOP (a suspended machine, a hung process) that no longer reads, the
    # simulator's close waited until the link's lease ran out: 7 to 12 s after SIGTERM.

    with hub() as (h, ep):
        est = Vdamp(ep, "estimator", "--log-level", "warning")
        try:
            wait_subscribed(h, wire.sample_key("flt16"))
            args = ("--device", "flt16", "--joints", "64", "--log-level", "warning")
            sim = Vdamp(ep, "sim", *args)
            try:
                estimates = Watch(h, wire.estimate_key("flt16"))
                estimates.wait_for(lambda m: True, what="an estimate")
                with frozen(est.pid):
                    time.sleep(4.0)  # the link to the frozen estimator fills up
                    took = sim.terminate()
                stderr = sim.stderr()
            finally:
                sim.terminate()
        finally:
            est.terminate()
    print(f"stopped in {took:.2f} s")
    assert_stopped_cleanly("sim", sim.proc.returncode, stderr, took)
