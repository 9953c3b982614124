"""`vdamp bench wire` times every kind's decoders and encoders and writes a table, JSON and PNG."""

from __future__ import annotations

import json
import os

import pytest

from tests.conftest import assert_png
from vdamp_dash.bench.wire import Timing, render_wire, wire_figure
from vdamp_dash.cli import main


@pytest.fixture
def cores():
    """``vdamp bench wire`` pins its process to one core: give the test process its cores back."""
    saved = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    yield
    if saved is not None:
        os.sched_setaffinity(0, saved)


def test_figure_draws_one_bar_per_operation_with_its_ratio():
    timings = [
        Timing("sample J=1", "json.loads", 2.0, 1.0, "json.loads"),
        Timing("sample J=1", "decode, new path", 1.0, 0.5, "json.loads"),
        Timing("sample J=1", "encode, old path", 6.0, 3.0, "json.dumps"),
    ]
    fig = wire_figure(timings, "known numbers")
    (ax,) = fig.axes
    assert ax.get_xscale() == "log"
    assert sorted(p.get_width() for p in ax.patches) == [0.5, 3.0]  # (no bar for a baseline)
    assert [t.get_text() for t in ax.texts] == ["0.50x (1.0 us)", "3.00x (6.0 us)"]


def test_the_command_writes_the_table_json_and_png(tmp_path, capsys, cores):
    out = tmp_path / "bw"
    assert main(["bench", "wire", "--number", "20", "--repeats", "1", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    doc = json.loads((out / "results.json").read_text())
    cases = {t["case"] for t in doc["timings"]}
    assert {"sample J=1", "sample J=100", "estimate J=1", "estimate J=100"} <= cases
    assert {"reference eq31", "config", "status"} <= cases
    for t in doc["timings"]:
        assert t["us"] > 0 and t["ratio"] > 0
        assert f"{t['case']:<22} {t['op']:<24}" in printed
    ops = {(t["case"], t["op"]) for t in doc["timings"]}
    for case in ("sample J=100", "estimate J=1"):
        for op in ("json.loads", "decode, old path", "decode, new path", "read (lists)"):
            assert (case, op) in ops
    assert "target: validating decoders <= json.loads" in printed
    # what it printed is the rendering of its results.json (docs/benchmarks.md's block is so)
    assert printed.startswith(render_wire(doc) + "\nresults: ")
    assert_png(out / "wire.png")


def test_an_out_that_is_a_file_is_refused_before_running(tmp_path, capsys):
    path = tmp_path / "file"
    path.write_text("x")
    assert main(["bench", "wire", "--out", str(path)]) != 0
    assert "is a file, not a folder" in capsys.readouterr().err
