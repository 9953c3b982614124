"""`vdamp bench record` draws what it measured into a PNG in `--out`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import assert_png
from vdamp_dash.bench import record
from vdamp_dash.bench.record import record_figure
from vdamp_dash.cli import main
from vdamp_dash.figures import pyplot, save_png

CASES = [
    {"joints": 1, "sent": 80_000, "dropped": 0, "lost": 0, "mb_per_min": 11.1},
    {"joints": 100, "sent": 80_000, "dropped": 3, "lost": 7, "mb_per_min": 565.0},
]
REPLAYS = [
    ("in-process (publisher discards)", 225.0),
    ("a Zenoh session, nobody subscribed", 64.0),
    ("offline re-estimation only", 337.0),
]


def test_record_figure_draws_size_losses_and_replay_speed_up(tmp_path):
    fig = record_figure(CASES, REPLAYS, "known numbers")
    size, loss, replay = fig.axes
    assert fig.get_suptitle() == "known numbers"

    (mb,) = size.containers
    np.testing.assert_allclose([b.get_height() for b in mb], [11.1, 565.0])
    assert size.get_yscale() == "log"
    assert [t.get_text() for t in size.get_xticklabels()] == ["J=1", "J=100"]
    assert [t.get_text() for t in size.texts] == ["11.1", "565"]

    dropped, lost = loss.containers
    assert [b.get_height() for b in dropped] == [0, 3]
    assert [b.get_height() for b in lost] == [0, 7]
    assert [t.get_text() for t in loss.texts] == ["0", "3", "0", "7"]
    ticks = [t.get_text() for t in loss.get_xticklabels()]
    assert ticks == ["J=1\nof 80,000 sent", "J=100\nof 80,000 sent"]
    assert [t.get_text() for t in loss.get_legend().get_texts()] == [
        "dropped (recorder)",
        "lost (sent, not read back)",
    ]
    assert loss.get_ylim()[1] > 7  # every bar inside the axes

    (speed,) = replay.containers
    bars = sorted(speed, key=lambda b: -b.get_y())  # first way on top
    np.testing.assert_allclose([b.get_width() for b in bars], [225.0, 64.0, 337.0])
    names = sorted(replay.get_yticklabels(), key=lambda t: -t.get_position()[1])
    assert [t.get_text() for t in names] == [name for name, _ in REPLAYS]
    (target,) = replay.get_lines()
    np.testing.assert_allclose(target.get_xdata(), [100.0, 100.0])
    assert target.get_linestyle() == "--"
    texts = [t.get_text() for t in replay.texts]
    assert {"225x", "64x", "337x"} <= set(texts) and " target >= 100x" in texts
    # the way below the target is told apart from those above it
    colours = [tuple(b.get_facecolor()) for b in bars]
    assert colours[0] == colours[2] != colours[1]
    assert replay.get_xlim()[1] > 337.0

    assert_png(save_png(fig, str(tmp_path / "record.png")))


def test_record_figure_keeps_the_target_in_view_when_every_replay_is_slower():
    fig = record_figure(CASES[:1], [("in-process (publisher discards)", 40.0)], target=100.0)
    _, _, replay = fig.axes
    assert replay.get_xlim()[1] > 100.0
    pyplot().close(fig)


@pytest.mark.slow
def test_bench_record_short_run_writes_its_figure(tmp_path, capsys, monkeypatch):
    drawn = []

    def spy(cases, replays, title):
        drawn.append((cases, replays))
        return record_figure(cases, replays, title)

    monkeypatch.setattr(record, "record_figure", spy)
    out = tmp_path / "fig"
    argv = ["bench", "record", "--joints", "1", "--duration", "1", "--replay-seconds", "2"]
    assert main([*argv, "--folder", str(tmp_path / "rec"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    # the tables printed are the rendering of its results.json (the README's block is so)
    results = json.loads((out / "results.json").read_text())
    assert record.render_record(results) + "\n" in text
    assert [c["joints"] for c in results["cases"]] == [1] and len(results["replays"]) == 3
    assert lines[-1] == f"figure: {out / 'record.png'}"
    assert_png(out / "record.png")
    # the tables are as before, and the figure has their numbers
    head = lines.index("| J | rate (Hz) | sent | written | dropped | read back | lost | MB/min |")
    row = lines[head + 2].strip("|").split("|")
    (cases, replays) = drawn[0]
    (case,) = cases
    assert case["joints"] == 1 and int(row[0]) == 1
    assert f"{case['sent']:,}" == row[2].strip() and f"{case['dropped']:,}" == row[4].strip()
    assert f"{case['lost']:,}" == row[6].strip() and f"{case['mb_per_min']:.2f}" == row[7].strip()
    assert case["sent"] == 2000  # 1 s at 1 kHz, a sample and an estimate per period
    head = lines.index("| where the replay publishes | x real time | messages | re-estimates |")
    printed = [line.strip("|").split("|")[:2] for line in lines[head + 2 : head + 5]]
    assert [w.strip() for w, _ in printed] == [w for w, _ in replays]
    assert [f"{v:.0f}" for _, v in replays] == [x.strip() for _, x in printed]
