"""``vdamp demo`` in a real headless Chromium: the charts move, the controls reach the wire.

The demo runs as a subprocess with multicast off and an explicit ``--listen`` endpoint; the
test's own Zenoh session ``--connect``\\s to it and watches ``vdamp/rig1/sample`` and the
estimator's status, so what the page does is checked where it matters: on the wire.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Iterator

import mcap.reader
import pytest
import zenoh

from tests.conftest import Demo, open_page, wait_until
from vdamp_dash import wire
from vdamp_dash.dashboard.web_flags import WINDOW_MAX_S, WINDOW_S
from vdamp_dash.zenoh_conf import test_config

pytestmark = pytest.mark.browser


class Wire:
    """The latest sample and estimator status of a device, as seen on the Zenoh network."""

    def __init__(self, session: zenoh.Session, device: str) -> None:
        self.session = session
        self.lock = threading.Lock()
        self.sample: wire.Sample | None = None
        self.estimator: wire.Status | None = None
        self.estimates: list[wire.Estimate] = []
        self._subs = [
            session.declare_subscriber(wire.sample_key(device), self._on_sample),
            session.declare_subscriber(wire.status_key(device), self._on_status),
            session.declare_subscriber(wire.estimate_key(device), self._on_estimate),
        ]

    def _on_sample(self, s: zenoh.Sample) -> None:
        msg = wire.decode_sample(s.payload.to_bytes())
        with self.lock:
            self.sample = msg

    def _on_status(self, s: zenoh.Sample) -> None:
        msg = wire.decode_status(s.payload.to_bytes())
        if msg.service == "estimator":
            with self.lock:
                self.estimator = msg

    def _on_estimate(self, s: zenoh.Sample) -> None:
        msg = wire.decode_estimate(s.payload.to_bytes())
        with self.lock:
            self.estimates = [*self.estimates[-99:], msg]

    def damping_ref(self) -> float | None:
        with self.lock:
            s = self.sample
        return None if s is None or s.damping_ref is None else float(s.damping_ref[0])

    def estimator_param(self, name: str):
        with self.lock:
            st = self.estimator
        return None if st is None or st.params is None else st.params.get(name)

    def config_rev(self) -> int | None:
        with self.lock:
            return self.estimates[-1].config_rev if self.estimates else None


@pytest.fixture(scope="module")
def on_wire(demo: Demo) -> Iterator[Wire]:
    with zenoh.open(test_config(connect=demo.endpoint)) as session:
        w = Wire(session, "rig1")
        wait_until(lambda: w.sample is not None, 60, what="a sample from the demo on the wire")
        yield w


def row(page, label: str):
    """The row of the control labelled ``label`` (viser: a label and its input side by side)."""
    xpath = (
        f"xpath=//label[normalize-space(.)='{label}']"
        "/ancestor::div[contains(@class,'mantine-Flex-root')][1]"
    )
    return page.locator(xpath).first


def number_box(page, label: str):
    return row(page, label).locator("input.mantine-NumberInput-input")


# Without a GPU, Chromium renders the 3D view in software and the page may paint only a few
# frames a second; Playwright's default click waits for the target to be still over two
# frames, so clicks are forced (the target is checked to be visible first).


def type_number(page, label: str, value: float) -> None:
    """Type ``value`` into the number box of a slider and press Enter, as a user would."""
    box = number_box(page, label)
    box.wait_for(state="visible")
    box.fill(f"{value:g}")
    box.press("Enter")


def choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the dropdown ``label`` (again if a forced click on the opening list
    was lost on a page too busy to take it), until the page shows it."""
    box = row(page, label).locator("input[role=combobox]")
    box.wait_for(state="visible")
    for _ in range(3):
        box.click(force=True)
        item = page.locator("[role=option]", has_text=option).first
        item.wait_for(state="visible")
        item.click(force=True)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            if box.input_value() == option:
                return
            time.sleep(0.1)
    raise AssertionError(f"the page did not take {option!r} in {label!r}")


def chart_hashes(page) -> list[str]:
    urls = page.evaluate(
        "() => [...document.querySelectorAll('.uplot canvas')].map(c => c.toDataURL())"
    )
    return [hashlib.sha1(u.encode()).hexdigest() for u in urls]


def test_the_charts_move(page):
    first = chart_hashes(page)
    assert len(first) >= 6
    # every chart redraws with new data (the window slides at 1 kHz)
    wait_until(
        lambda: all(a != b for a, b in zip(first, chart_hashes(page), strict=True)),
        60,
        interval=0.5,
        what="every chart to change",
    )
    title = page.evaluate(
        "() => [...document.querySelectorAll('.uplot .u-title')].map(t => t.textContent)"
    )
    assert any("Torque" in t for t in title) and any("Damping" in t for t in title)


def test_reference_from_the_page_reaches_the_wire_and_the_number_box_works(page, on_wire):
    # the demo starts on eq. 31; a constant profile is one choice away
    choose(page, "profile", "constant")
    wait_until(lambda: on_wire.damping_ref() == 3.0, 60, what="damping_ref 3.0 (constant)")
    # a value typed into the slider's number box takes effect like a slider move
    type_number(page, "D_d (N m s/rad)", 5.5)
    wait_until(lambda: on_wire.damping_ref() == 5.5, 60, what="damping_ref 5.5 on the wire")
    # a new tab shows the same (server-level) controls; a reload comes back to them. The first
    # tab leaves first: two software-rendered tabs of the demo starved each other on a loaded
    # 2-core CI machine (the second showed no controls in 60 s)
    url = page.url
    page.goto("about:blank")
    other = open_page(page.context.browser, url)
    try:
        wait_until(
            lambda: number_box(other, "D_d (N m s/rad)").input_value() == "5.5",
            60,
            what="the second tab to show 5.5",
        )
        other.reload()
        wait_until(
            lambda: number_box(other, "D_d (N m s/rad)").input_value() == "5.5",
            60,
            what="the reloaded tab to show 5.5",
        )
    finally:
        other.close()


def test_estimator_parameter_from_the_page_is_adopted(page, on_wire):
    rev = wait_until(lambda: on_wire.config_rev() is not None, 60, what="an estimate")
    rev = on_wire.config_rev()
    thumb = row(page, "λ_min").locator("[role=slider]")
    thumb.focus()
    for _ in range(40):  # a slider moved with the keyboard, 0.001 a step, to 0.945
        shown = float(number_box(page, "λ_min").input_value())
        if abs(shown - 0.945) < 5e-4:
            break
        thumb.press("ArrowLeft" if shown > 0.945 else "ArrowRight")
        time.sleep(0.05)  # a busy page may take a key late, or drop it
    wait_until(
        lambda: on_wire.estimator_param("lambda_min") == pytest.approx(0.945),
        60,
        what="the estimator's status to report lambda_min 0.945 "
        f"(the page shows {number_box(page, 'λ_min').input_value()})",
    )
    assert on_wire.config_rev() > rev  # later estimates carry the new configuration
    type_number(page, "λ_c", 0.9)
    wait_until(
        lambda: on_wire.estimator_param("lambda_c") == pytest.approx(0.9),
        60,
        what="lambda_c 0.9 adopted",
    )


def test_an_invalid_reference_is_refused_with_a_notification(page, on_wire):
    choose(page, "profile", "sine")
    type_number(page, "mean (N m s/rad)", 2.0)
    wait_until(lambda: on_wire.damping_ref() is not None, 10, what="a sample")
    # amplitude 4 around a mean of 2 would ask for negative damping: wire.Reference refuses it
    type_number(page, "amplitude (N m s/rad)", 4.0)
    note = page.get_by_text("Reference not sent")
    note.first.wait_for(timeout=30_000)
    assert page.get_by_text("outside [0, 100]").count() >= 1
    # and the control goes back to its last valid value
    wait_until(
        lambda: number_box(page, "amplitude (N m s/rad)").input_value() == "1",
        60,
        what="the amplitude back at its last valid value",
    )
    # nothing negative ever reached the device
    for _ in range(20):
        ref = on_wire.damping_ref()
        assert ref is None or ref >= 0.0


def test_order_change_redraws_the_coefficient_chart(page, on_wire):
    type_number(page, "order n", 3)
    wait_until(lambda: on_wire.estimator_param("order") == 3, 60, what="order 3 adopted")

    def legend() -> str:
        return page.evaluate(
            "() => [...document.querySelectorAll('.uplot .u-legend')].map(l => l.textContent)"
            ".join(' | ')"
        )

    wait_until(lambda: "w3" in legend(), 60, interval=0.5, what="a third coefficient in the chart")
    first = chart_hashes(page)
    wait_until(
        lambda: chart_hashes(page)[-1] != first[-1], 30, interval=0.5, what="the new chart to move"
    )
    type_number(page, "order n", 2)
    wait_until(lambda: on_wire.estimator_param("order") == 2, 60, what="order 2 again")


def test_record_then_replay_from_the_page(page, demo):
    page.get_by_text("Recording and replay").first.click(force=True)
    record = page.get_by_role("button", name="Record", exact=True)
    record.wait_for(state="visible")
    record.click(force=True)
    page.get_by_text("● recording").first.wait_for(timeout=60_000)
    page.wait_for_timeout(2000)  # two seconds of the live demo
    page.get_by_role("button", name="Stop recording").click(force=True)
    page.get_by_text("saved ").first.wait_for(timeout=60_000)
    files = list(demo.recordings.glob("*.mcap"))
    assert files and files[0].stat().st_size > 10_000
    # uploads: a recording is checked and saved under a safe name; anything else is refused
    upload = page.locator("input[type=file]").first
    upload.set_input_files(
        files=[{"name": "my run.mcap", "mimeType": "application/octet-stream",
                "buffer": files[0].read_bytes()}]
    )  # fmt: skip
    page.get_by_text("Recording uploaded").first.wait_for(timeout=60_000)
    wait_until(lambda: (demo.recordings / "my_run.mcap").exists(), 30, what="the upload saved")
    upload.set_input_files(
        files=[{"name": "notes.mcap", "mimeType": "text/plain", "buffer": b"hello"}]
    )
    page.get_by_text("Upload refused").first.wait_for(timeout=60_000)
    assert page.get_by_text("not an MCAP file").count() >= 1
    assert not (demo.recordings / "notes.mcap").exists()
    choose(page, "recording", files[0].name)
    # the session browser lists it (the recordings folder only); play it
    wait_until(
        lambda: (
            row(page, "recording").locator("input[role=combobox]").input_value() == files[0].name
        ),
        60,
        what="the browser to select the new recording",
    )
    # the charts show the live window (WINDOW_S, the demo has run longer), then the replay: the
    # recording's seconds at most. On a loaded machine the two clicks can take seconds, and a
    # recording as long as the window would not tell them apart: the window is widened then.
    with open(files[0], "rb") as fh:
        stats = mcap.reader.make_reader(fh).get_summary().statistics
    recorded_s = (stats.message_end_time - stats.message_start_time) / 1e9
    assert 1.0 < recorded_s < 50.0, recorded_s

    def spans() -> list[float]:
        return [x1 - x0 for x0, x1, *_ in page.evaluate(X_RANGES)]

    widened = recorded_s + 1.5 > WINDOW_S
    if widened:
        type_number(page, "window (s)", WINDOW_MAX_S)
    try:
        wait_until(
            lambda: min(spans()) > recorded_s + 1.0,
            60,
            interval=0.5,
            what=f"the live charts to span more than the recording ({recorded_s:.1f} s)",
        )
        page.get_by_role("button", name="Play", exact=True).click(force=True)
        page.get_by_text("Replay", exact=True).first.wait_for(timeout=60_000)
        wait_until(
            lambda: max(spans()) <= recorded_s + 0.5,
            60,
            interval=0.5,
            what=f"the charts to show the replay ({recorded_s:.1f} s recorded)",
        )
        page.get_by_role("button", name="Back to live").click(force=True)
        wait_until(
            lambda: page.get_by_text("Replay", exact=True).count() == 0,
            60,
            interval=0.5,
            what="the replay banner to go",
        )
    finally:
        if widened:  # the module's later tests see the default window
            type_number(page, "window (s)", WINDOW_S)


def test_html_in_a_status_from_the_wire_is_shown_as_text_not_run(page, on_wire):
    """viser renders raw HTML in markdown, scripts included: a status whose service name and
    last_error carry HTML must show it as text, and no element of it may reach the page."""
    service = '<b id="vdamp-svc">svc</b>'
    error = '<img id="vdamp-pwned" src="x" onerror="window.__vdampPwned = 1"> | *x*'
    status = wire.Status(service, "rig1", time.time_ns(), 1, 1.0, {}, 1.0, last_error=error)

    def shown() -> bool:
        on_wire.session.put(wire.status_key("rig1"), status.to_json())
        return page.evaluate(
            "(t) => document.body.textContent.includes(t)", '<img id="vdamp-pwned"'
        )

    wait_until(shown, 30, interval=0.5, what="the status's last_error shown as text")
    assert page.evaluate("document.body.textContent.includes('<b id=\"vdamp-svc\">svc</b>')")
    assert page.evaluate("document.body.textContent.includes('| *x*')")  # markdown as text too
    assert page.locator("#vdamp-pwned").count() == 0
    assert page.locator("#vdamp-svc").count() == 0
    assert page.evaluate("window.__vdampPwned === undefined")


#: each chart's first and last x, its x scale, and its first x values, from viser's test
#: registry of its charts
X_RANGES = """() => Object.values((window.__viserTestpoints || {}).uplots || {}).map(({chart}) => {
  const x = chart.data[0]; const s = chart.scales.x;
  return [x[0], x[x.length - 1], s.min, s.max, Array.from(x.slice(0, 5))]; })"""


def _whole_windows(page, window_s: float = 10.0) -> bool:
    """Every chart's x scale is the window, ``[-window_s, 0]``, and its data (seconds before
    the newest sample or estimate) end within a refresh of 0 and span more than a second."""
    ranges = page.evaluate(X_RANGES)
    return len(ranges) >= 6 and all(
        s0 == -window_s and s1 == 0.0 and -0.5 <= x1 <= 0.0 and -window_s - 0.01 <= x0 < -1.0
        for x0, x1, s0, s1, _ in ranges
    )


def test_a_tab_opened_on_a_running_demo_shows_each_charts_whole_window(browser, demo, on_wire):
    """A tab opened on a demo that has run for seconds shows the whole window in every chart,
    and keeps it as the data come.

    viser's uPlot component, with an automatic x scale, could keep for good an x range of a
    slice near the data's start (the chart then stood still on a second of data, or on none):
    in 5 of 6 tabs opened 8 s into a demo in session 11, and in 1 of about 8 suite runs on a
    loaded machine in session 16 after a fix that only made it rarer. The x scale is fixed to
    the window now (``charts.scales``)."""
    wait_until(
        lambda: on_wire.sample is not None and on_wire.sample.seq > 5000,
        60,
        what="5 s of samples from the demo",
    )
    page = open_page(browser, demo.url)
    try:
        page.wait_for_function("document.querySelectorAll('.uplot canvas').length >= 6")
        wait_until(
            lambda: _whole_windows(page), 60, interval=0.5, what="every chart's x range on its data"
        )
        first = page.evaluate(X_RANGES)
        # the data move on (the x scale stays): every chart's first x values change (each is
        # the time before the newest sample)
        wait_until(
            lambda: all(a[4] != b[4] for a, b in zip(first, page.evaluate(X_RANGES), strict=True)),
            30,
            interval=0.25,
            what="every chart's data to move on",
        )
        later = page.evaluate(X_RANGES)
        assert _whole_windows(page), later
    finally:
        page.close()
