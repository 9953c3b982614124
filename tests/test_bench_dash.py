"""``vdamp bench dash``'s counters in the page, in a real browser (no demo needed)."""

from __future__ import annotations

import re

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
