"""``vdamp bench dash``'s counters in the page, in a real browser (no demo needed)."""

from __future__ import annotations

import re

from tests.conftest import assert_png
from vdamp_dash.bench import dash

PAGE = """<div class="uplot"><canvas id="chart" width="20" height="20"></canvas></div>
<canvas id="other" width="20" height="20"></canvas>"""

#: over animation frames: one chart redraw, a frame with none, two redraws in one frame, a
#: clear of a canvas that is not a chart; then a few frames so the counting loop sees them all
SEQUENCE = """() => new Promise((resolve) => {
  const chart = document.getElementById('chart').getContext('2d');
  const other = document.getElementById('other').getContext('2d');
  const start = [window.__vdampRedraws, window.__vdampFrames, window.__vdampChartFrames];
  const steps = [
    () => chart.clearRect(0, 0, 20, 20),
    () => {},
    () => { chart.clearRect(0, 0, 20, 20); chart.clearRect(0, 0, 20, 20); },
    () => other.clearRect(0, 0, 20, 20),
    () => {}, () => {}, () => {},
  ];
  let i = 0;
  function step() {
    if (i < steps.length) { steps[i++](); requestAnimationFrame(step); return; }
    const end = [window.__vdampRedraws, window.__vdampFrames, window.__vdampChartFrames];
    resolve(end.map((v, k) => v - start[k]));
  }
  requestAnimationFrame(step);
})"""


def test_counts_redraws_and_the_frames_that_show_them(browser):
    page = browser.new_page()
    try:
        page.add_init_script(dash._COUNT_REDRAWS)  # as the bench adds it: before the page
        page.route("http://127.0.0.1:9/", lambda r: r.fulfill(body=PAGE, content_type="text/html"))
        page.goto("http://127.0.0.1:9/")
        page.wait_for_function("window.__vdampFrames > 2")
        redraws, frames, shown = page.evaluate(SEQUENCE)
        after = page.evaluate(dash._COUNTERS)
    finally:
        page.close()
    assert redraws == 3  # the other canvas is not a chart
    assert shown == 2  # two redraws in one frame show once
    assert frames >= 7  # a frame per step at least
    assert after[2] <= after[1]


def _args(**kw):
    import argparse

    parser = argparse.ArgumentParser()
    dash.add_dash_arguments(parser)
    args = parser.parse_args([])
    for k, v in kw.items():
        setattr(args, k, v)
    return args


def test_the_report_judges_both_budgets_and_gives_the_machines_speed(capsys):
    """The verdict (exit status 1 when a budget is missed), and the machine's speed before and
    after the run, which tells a slow host apart from a slow page."""
    base = dict(cpu=12.0, threads={}, load=(1.0, 1.0, 1.0), raf_hz=30.0, probe_ms=(41.0, 77.0))
    assert dash._report(_args(), dash.Result(shown_hz=20.0, **base)) == 0
    out = capsys.readouterr().out
    assert re.search(r"\| machine speed: a fixed loop, ms \(before, after\) +\| +41 77 \|", out)
    assert dash._report(_args(), dash.Result(shown_hz=19.9, **base)) == 1
    out = capsys.readouterr().out
    assert re.search(r"chart refreshes shown by the page \(Hz\) +\| +19\.9 \| +>= 20 \| NO", out)
    assert dash._report(_args(), dash.Result(shown_hz=25.0, **{**base, "cpu": 50.1})) == 1
    assert dash._report(_args(no_browser=True), dash.Result(**base)) == 0


def test_the_run_is_sampled_each_second_from_the_process_and_the_page(tmp_path):
    """``_measure`` on a real process: a row each second at most, each rate the counters' change over
    that row's own interval; the figure draws those rows and the budgets."""
    import subprocess
    import sys

    busy = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    calls = []

    def counters():  # the page's [redraws, frames, frames showing a redraw], growing
        calls.append(None)
        n = len(calls)
        return [6 * n, 30 * n, 20 * n]

    try:
        cpu, threads, line = dash._measure(busy, 2.5, counters)
    finally:
        busy.kill()
        busy.wait()
    # a row a second at most (3 over 2.5 s; fewer when a sleep overran on a busy machine)
    assert 1 <= len(line.t) <= 3 and line.t == sorted(line.t) and line.t[-1] >= 2.5
    spans = [line.t[0]] + [b - a for a, b in zip(line.t, line.t[1:], strict=False)]
    for span, shown, frames in zip(spans, line.shown_hz, line.raf_hz, strict=True):
        assert abs(shown * span - 20) < 1e-9 and abs(frames * span - 30) < 1e-9
    # a busy loop ran (its share of the cores is the machine's load's to say: 5.8 % once)
    assert cpu > 0 and all(c >= 0 for c in line.cpu)
    assert threads

    r = dash.Result(cpu=cpu, threads=threads, load=(0, 0, 0), shown_hz=21.0, raf_hz=33.0,
                    chromium_cpu=140.0, timeline=line)  # fmt: skip
    fig = dash.timeline_figure(r)
    top, bottom = fig.axes
    drawn = {ln.get_label(): list(ln.get_ydata()) for ln in top.lines + bottom.lines}
    assert drawn["chart refreshes shown (mean 21.0)"] == line.shown_hz
    assert drawn["page animation frames (mean 33.0)"] == line.raf_hz
    assert drawn[f"demo (mean {cpu:.1f} %)"] == line.cpu
    assert drawn["budget >= 20"] == [20, 20] and drawn["demo budget <= 50 %"] == [50, 50]
    path = dash.plot_timeline(r, str(tmp_path / "out" / "dash.png"))
    assert assert_png(path).shape[0] > 300


def test_without_a_tab_the_figure_has_the_cpu_alone(tmp_path):
    line = dash.Timeline([1.0, 2.0], [12.0, 14.0], [float("nan")] * 2, [float("nan")] * 2,
                         [float("nan")] * 2)  # fmt: skip
    fig = dash.timeline_figure(dash.Result(cpu=13.0, threads={}, load=(0, 0, 0), timeline=line))
    (ax,) = fig.axes
    assert [list(ln.get_ydata()) for ln in ax.lines][0] == [12.0, 14.0]


def test_an_out_that_is_a_file_is_refused_before_the_run(tmp_path, capsys):
    taken = tmp_path / "taken"
    taken.write_text("not a folder")
    assert dash.run_dash(_args(out=str(taken))) == 2
    assert f"--out {taken}: is a file, not a folder" in capsys.readouterr().out
