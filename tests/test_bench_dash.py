"""``vdamp bench dash``'s counters in the page, in a real browser (no demo needed)."""

from __future__ import annotations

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
