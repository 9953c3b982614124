"""Faults ``vdamp sim`` must survive: floods of live changes (references, excitations), a stop
during such a flood. The simulator runs as a subprocess connected to a hub session of the test,
which publishes what a broken or hostile dashboard would."""

from __future__ import annotations

import time

import pytest

from tests.conftest import wait_until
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


#: samples the simulator must publish during a flood (its own count, in its status): at
#: 1 kHz a fraction of a second, where it published none when it stalled
PUBLISHED_DURING = 300
#: generous: the machines running the tests may be slow and busy (a flood loads them more)
FLOOD_TIMEOUT = 60.0


def _published(m) -> int:
    return m.counts.get("published", 0)


def _is_status(m) -> bool:
    return isinstance(m, wire.Status)


def _flood(changes, *args, check=None):
    """Run ``vdamp sim`` 1 kHz and flood it with ``changes`` (key, payload) in turn until its
    status shows :data:`PUBLISHED_DURING` more samples published since the flood began (the
    simulator's own count: the test's subscriber shares its GIL with the flood and would see
    fewer); then, the flood paused, call ``check(hub, statuses)`` if given; then flood again
    and stop it with SIGTERM during the flood. Returns (changes sent, that status, seconds to
    stop, returncode, stderr)."""
    with hub() as (h, ep):
        sim = Vdamp(ep, "sim", "--device", "flt9", "--rate", "1000", *args)
        try:
            statuses = Watch(h, wire.status_key("flt9"))
            wait_subscribed(h, "vdamp/flt9/sim/excitation")
            wait_subscribed(h, wire.reference_key("flt9"))
            first = statuses.wait_for(_is_status, what="a first status")
            with flooding(lambda k: h.put(*changes[k % len(changes)])) as sent:
                begun = statuses.wait_for(
                    lambda m: _is_status(m) and m.stamp_ns > first.stamp_ns,
                    timeout=FLOOD_TIMEOUT,
                    what="a status made during the flood",
                )
                during = statuses.wait_for(
                    lambda m: (
                        _is_status(m) and _published(m) >= _published(begun) + PUBLISHED_DURING
                    ),
                    timeout=FLOOD_TIMEOUT,
                    what=f"{PUBLISHED_DURING} more samples published during the flood",
                )
            if check is not None:
                check(h, statuses)
            with flooding(lambda k: h.put(*changes[k % len(changes)])) as again:
                wait_until(lambda: again[0] >= 1000, what="the flood on again")
                took = sim.terminate()  # while the flood goes on
            stderr = sim.stderr()
        finally:
            sim.terminate()
    print(
        f"{sent[0]} + {again[0]} changes sent; counts {dict(during.counts)} in the first flood;"
        f" stopped in {took:.2f} s"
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

    def the_next_reference_is_applied(h, statuses):
        # once the flood's backlog is through (two statuses with the same counts: a reference
        # arriving behind more than 64 waiting is refused, by design), one reference is applied
        def taken(m):
            return m.counts.get("references", 0) + m.counts.get("references_rejected", 0)

        seen = []
        statuses.wait_for(
            lambda m: _is_status(m) and (seen.append(taken(m)) or seen[-2:] == [taken(m)] * 2),
            timeout=FLOOD_TIMEOUT,  # (the backlog drains slowly on a loaded machine)
            what="the flood's references all taken",
        )
        h.put(wire.reference_key("flt9"), b'{"profile":"constant","value":7}')
        statuses.wait_for(
            lambda m: _is_status(m) and (m.extra.get("reference") or {}).get("value") == 7,
            what="the reference sent after the flood applied",
        )

    _, during, took, rc, stderr = _flood(
        changes, "--log-level", "warning", check=the_next_reference_is_applied
    )
    assert_stopped_cleanly("sim", rc, stderr, took)
    c = during.counts
    # the samples were published while references came (taken, or refused as too many waiting)
    assert c["references"] + c.get("references_rejected", 0) > 100, c


def test_a_flood_of_refused_changes_is_logged_without_flooding():
    # Each refused excitation (and each reference the rig refused) was logged on a line of its
    # own: 32,804 lines in 3 s of flood here.
    changes = [
        ("vdamp/flt9/sim/excitation", b'{"amplitude":"big"}'),
        ("vdamp/flt9/sim/excitation", b'{"nope":1}'),
        ("vdamp/flt9/sim/excitation", b"[]"),
    ]
    _, _, took, rc, stderr = _flood(changes, "--log-level", "warning")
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
    # Behaviour asserted, not a rate (on a loaded machine it may skip samples for want of CPU):
    # the samples go on, every change is applied or merged, the last one is the one in force,
    # no RecursionError, the stop works.
    key = "vdamp/flt10/sim/excitation"
    with hub() as (h, ep):
        sim = Vdamp(ep, "sim", "--device", "flt10", "--blend", "2", "--log-level", "warning")
        try:
            statuses = Watch(h, wire.status_key("flt10"))
            wait_subscribed(h, key)
            first = statuses.wait_for(_is_status, what="a first status")
            k = 0
            begun = None
            deadline = time.monotonic() + FLOOD_TIMEOUT
            while True:
                h.put(key, b'{"amplitude":%.3f}' % (0.2 + 0.001 * (k % 500)))
                k += 1
                time.sleep(0.0002)
                if k % 100:
                    continue
                last = [m for m in statuses.messages[-3:] if _is_status(m)][-1]
                if begun is None:
                    if last.stamp_ns > first.stamp_ns:
                        begun = last  # a status made during the flood
                elif _published(last) >= _published(begun) + 4 * PUBLISHED_DURING:
                    break
                assert time.monotonic() < deadline, (
                    f"the simulator published {_published(last) - _published(begun or last)}"
                    f" samples in {FLOOD_TIMEOUT:g} s of flood"
                )
            h.put(key, b'{"amplitude":0.777}')
            last = statuses.wait_for(
                lambda m: _is_status(m) and m.extra.get("excitation", {}).get("amplitude") == 0.777,
                what="the last change applied",
            )
            assert sim.running(), sim.stderr()
            took = sim.terminate()
            stderr = sim.stderr()
        finally:
            sim.terminate()
    c = last.counts
    published = _published(last) - _published(begun)
    dropped = c["dropped"] - begun.counts["dropped"]
    print(
        f"{k + 1} changes sent; {published} samples published and {dropped} skipped from the"
        f" flood's first status to the last change; counts {dict(c)}; stopped in {took:.2f} s"
    )
    assert_stopped_cleanly("sim", sim.proc.returncode, stderr, took)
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
