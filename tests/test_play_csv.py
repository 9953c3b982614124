"""``vdamp play-csv``: a logged CSV streamed as a device, on a real Zenoh session."""

from __future__ import annotations

import logging
import math
import re
import threading

import numpy as np
import pytest

from tests.test_services_util import Vdamp, Watch, hub, peer, status_of, wait_subscribed
from vdamp_dash import wire
from vdamp_dash.cli import main
from vdamp_dash.csvlog import CsvError
from vdamp_dash.play_csv import check_csv, play


def _write(path, rows, header="t,velocity,torque,damping_ref"):
    lines = [",".join(x if isinstance(x, str) else repr(float(x)) for x in r) for r in rows]
    path.write_text(header + "\n" + "\n".join(lines) + "\n")
    return str(path)


def _log(n=200, dt=0.001):
    t = np.arange(n) * dt
    v = np.sin(2 * np.pi * 2 * t) + 0.1
    return t, v, 3.0 * v


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", "the file is empty"),
        ("t,velocity\n0,1\n", "lacks column(s) torque"),
        ("t,velocity,torque\n0,1,2\n0.001,x,2\n", "line 3, column 'velocity': not a number"),
        ("t,velocity,torque\n0,1,2\n0.002,1,2\n0.001,1,2\n", "line 4, column 't': time goes back"),
        ("t,velocity,torque\n0,1,2\nnan,1,2\n", "line 3, column 't': nan is not a time"),
        ("t,velocity,torque\n", "no rows after the header"),
        ("t,velocity,torque\n0,1\n", "line 2: 2 columns, the header has 3"),
    ],
)
def test_bad_files_are_refused_naming_line_and_column(tmp_path, capsys, text, expected):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(CsvError, match=expected.replace("(", r"\(").replace(")", r"\)")):
        check_csv(str(path))
    assert main(["play-csv", str(path), "--device", "c1", "--no-multicast"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and expected in err


def test_cli_errors(tmp_path, capsys):
    good = _write(tmp_path / "g.csv", [(0, 1, 3, 3)])
    assert main(["play-csv", str(tmp_path / "nope.csv"), "--device", "c1"]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["play-csv", good, "--device", "bad/name"]) == 2
    assert "--device 'bad/name'" in capsys.readouterr().err
    assert main(["play-csv", good, "--device", "c1", "--speed", "0"]) == 2
    err = capsys.readouterr().err
    assert "--speed 0.0: must be in [0.001, 1000]; a CSV streams as a device does" in err, err
    assert "vdamp estimate FILE estimates it as fast as possible" in err, err
    assert main(["play-csv", good, "--device", "c1", "--speed", "2000"]) == 2
    err = capsys.readouterr().err
    assert "--speed 2000.0: must be in [0.001, 1000]" in err and "as fast" not in err, err
    assert main(["play-csv", good, "--device", "c1", "--speed", "1e-300"]) == 2
    assert "--speed 1e-300: must be in [0.001, 1000]" in capsys.readouterr().err


def test_rows_become_samples_on_their_recorded_schedule(tmp_path):
    t, v, tau = _log(200)
    rows = [(f"{a:.3f}", b, c, 3.0) for a, b, c in zip(t, v, tau, strict=True)]
    rows[50] = (rows[50][0], "nan", rows[50][2], 3.0)  # a sensor glitch
    path = _write(tmp_path / "log.csv", rows)
    info = check_csv(path)
    assert (info.rows, info.columns) == (200, ("damping_ref",))
    assert info.interval == pytest.approx(0.001)
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/c1/sample")
        statuses = Watch(h, "vdamp/c1/status")
        wait_subscribed(s, "vdamp/c1/sample")
        counts = play(s, path, "c1", speed=4.0)
        last = samples.wait_for(lambda m: m.seq == 199)
        st = statuses.wait_for(status_of("play-csv", published=199))
    assert counts["published"] == 199 and counts["rejected"] == 1
    got = {m.seq: m for m in samples.messages}
    assert sorted(got) == [k for k in range(200) if k != 50]  # the NaN row: a gap
    vel = np.array([got[k].velocity[0] for k in sorted(got)])
    np.testing.assert_allclose(vel, np.delete(v, 50), rtol=1e-11)
    assert all(m.damping_ref[0] == 3.0 for m in got.values())
    # stamps on the recorded schedule, divided by the speed
    stamps = np.array([got[k].stamp_ns for k in sorted(got)])
    np.testing.assert_allclose(np.diff(stamps[:49]), 0.001 / 4 * 1e9, atol=2)
    assert last.stamp_ns - got[0].stamp_ns == pytest.approx(0.199 / 4 * 1e9, abs=2)
    # no position column: the integral of the velocity (trapezoids)
    pos = 0.0
    for k in range(1, 50):
        pos += 0.5 * (v[k] + v[k - 1]) * (t[k] - t[k - 1])
    assert got[49].position[0] == pytest.approx(pos, rel=1e-9)
    assert st.extra["rows"] == 200 and st.extra["speed"] == 4.0


def test_one_absurd_velocity_is_rejected_alone(tmp_path):
    """A velocity beyond the wire's bounds is one rejected row; the position integrated from
    the velocities does not take it in (it carried every later row out of bounds)."""
    t, v, tau = _log(200)
    rows = [(f"{a:.3f}", b, c, 3.0) for a, b, c in zip(t, v, tau, strict=True)]
    rows[100] = (rows[100][0], 2e9, rows[100][2], 3.0)
    path = _write(tmp_path / "log.csv", rows)
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/c2/sample")
        wait_subscribed(s, "vdamp/c2/sample")
        counts = play(s, path, "c2", speed=4.0)
        samples.wait_for(lambda m: m.seq == 199)
    assert counts["published"] == 199 and counts["rejected"] == 1
    got = {m.seq: m for m in samples.messages}
    assert max(abs(m.position[0]) for m in got.values()) < 1.0


def test_a_rejected_row_is_named_by_its_line(tmp_path):
    t, v, tau = _log(20)
    rows = [(f"{a:.3f}", b, c, 3.0) for a, b, c in zip(t, v, tau, strict=True)]
    rows[5] = (rows[5][0], "nan", rows[5][2], 3.0)  # line 7: the header is line 1
    path = _write(tmp_path / "log.csv", rows)
    with hub() as (h, ep), peer(ep) as s:
        statuses = Watch(h, "vdamp/c5/status")
        wait_subscribed(s, "vdamp/c5/status")
        counts = play(s, path, "c5", speed=4.0)
        st = statuses.wait_for(status_of("play-csv", rejected=1), what="the final status")
    assert counts["rejected"] == 1 and counts["published"] == 19
    assert st.last_error == f"sample 5 ({path} line 7): velocity[0]: must be finite, got nan"


def test_an_integrated_position_stays_within_the_wire_bounds(tmp_path):
    """A fast joint spun for long (no position column): the integral is taken back by whole
    turns instead of leaving the wire's bounds and getting every later row rejected."""
    rows = [(k * 1.0, 9e5, 1.0) for k in range(5)] + [(5.0, 1.0, 1.0)]
    path = _write(tmp_path / "spin.csv", rows, header="t,velocity,torque")
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/c6/sample")
        wait_subscribed(s, "vdamp/c6/sample")
        counts = play(s, path, "c6", speed=1000.0)
        samples.wait_for(lambda m: m.seq == 5, what="the last row")
    assert counts["published"] == 6 and counts["rejected"] == 0
    pos = [m.position[0] for m in sorted(samples.messages, key=lambda m: m.seq)]
    assert all(abs(p) <= wire.LIMIT_MOTION for p in pos), pos
    assert pos[1] == 9e5  # within bounds: the integral itself
    for k in range(2, 6):  # beyond: the same angle
        true = 9e5 * min(k, 4) + (0.5 * (9e5 + 1.0) if k == 5 else 0.0)
        assert abs(math.remainder(pos[k] - true, 2 * math.pi)) < 1e-6, (k, pos[k], true)


@pytest.mark.parametrize(
    ("rows", "expected"),
    [
        ([(-1e308, 1, 1), (1e308, 1, 1)], "line 3, column 't': 1e+308 is more than 1e+09 s after"),
        ([(0, 1, 1), (1e300, 1, 1)], "line 3, column 't': 1e+300 is more than 1e+09 s after"),
    ],
)
def test_times_spanning_more_than_int64_nanoseconds_are_refused(tmp_path, capsys, rows, expected):
    path = _write(tmp_path / "far.csv", rows, header="t,velocity,torque")
    with pytest.raises(CsvError, match=re.escape(expected)):
        check_csv(path)
    assert main(["play-csv", path, "--device", "c1", "--no-multicast"]) == 2
    assert expected in capsys.readouterr().err


def test_a_long_pause_in_the_file_is_announced(tmp_path):
    path = _write(tmp_path / "gap.csv", [(0, 1, 1), (0.001, 1, 1), (500.0, 1, 1), (500.001, 1, 1)],
                  header="t,velocity,torque")  # fmt: skip
    info = check_csv(path)
    assert info.longest_gap == (pytest.approx(499.999), 4)  # line 4 (after the header)
    # (a handler of its own: the CLI tests before this one set the vdamp loggers up)
    lines: list[str] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: lines.append(record.getMessage())
    logger = logging.getLogger("vdamp.play-csv")
    level = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.WARNING)
    stop = threading.Event()
    try:
        with hub() as (h, ep), peer(ep) as s:
            threading.Timer(1.0, stop.set).start()
            play(s, path, "c3", stop=stop, info=info)
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)
    assert any("line 4 comes 500 s after the row before it" in line for line in lines), lines


def test_loop_starts_over_with_seq_continuing(tmp_path):
    t, v, tau = _log(50)
    path = _write(
        tmp_path / "log.csv",
        [(f"{a:.3f}", b, c, 0.5, 1.0) for a, b, c in zip(t, v, tau, strict=True)],
        header="t,velocity,torque,position,normal_force",
    )
    stop = threading.Event()
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/c2/sample")
        wait_subscribed(s, "vdamp/c2/sample")
        options = {"loop": True, "stop": stop, "speed": 5.0}
        worker = threading.Thread(target=play, args=(s, path, "c2"), kwargs=options)
        worker.start()
        samples.wait_for(lambda m: m.seq >= 130, what="a third pass")
        stop.set()
        worker.join(5)
        assert not worker.is_alive()
    got = {m.seq: m for m in samples.messages}
    assert got[0].velocity[0] == got[50].velocity[0] == got[100].velocity[0]
    assert got[50].position[0] == 0.5 and got[50].normal_force[0] == 1.0
    stamps = [got[k].stamp_ns for k in sorted(got)]
    assert stamps == sorted(stamps)
    # one pass lasts the recording plus one row interval
    assert got[50].stamp_ns - got[0].stamp_ns == pytest.approx(0.050 / 5 * 1e9, abs=2)


def test_cli_streams_the_file_and_exits(tmp_path):
    t, v, tau = _log(300)
    path = _write(tmp_path / "log.csv", list(zip(t, v, tau, [2.0] * 300, strict=True)))
    with hub() as (h, ep):
        samples = Watch(h, "vdamp/c3/sample")
        with Vdamp(ep, "play-csv", path, "--device", "c3", "--speed", "2") as proc:
            assert proc.proc.wait(60) == 0, proc.stderr()
            assert "published 300 samples" in proc.stderr()
        # every one: the player waits for the hub's subscription before its first row (it lost
        # the first ones on a loaded machine)
        assert [m.seq for m in samples.messages] == list(range(300))
        assert all(isinstance(m, wire.Sample) for m in samples.messages)


def test_loops_counts_whole_passes_only(tmp_path):
    """A pass stopped part-way (Ctrl-C while looping) is not counted in ``loops``."""
    rows = [(f"{0.02 * k:.2f}", 1.0, 3.0, 3.0) for k in range(3)]
    path = _write(tmp_path / "three.csv", rows)
    stop = threading.Event()
    result: dict = {}
    with hub() as (h, ep), peer(ep) as s:
        samples = Watch(h, "vdamp/c9/sample")
        wait_subscribed(s, "vdamp/c9/sample")

        def run() -> None:
            result.update(play(s, path, "c9", loop=True, stop=stop))

        worker = threading.Thread(target=run)
        worker.start()
        samples.wait_for(lambda m: m.seq >= 4, what="the second pass under way")
        stop.set()
        worker.join(5)
        assert not worker.is_alive()
    assert result["rejected"] == 0 and result["published"] >= 5
    assert result["loops"] == result["published"] // len(rows), result
