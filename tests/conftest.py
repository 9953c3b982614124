"""Shared fixtures: ``vdamp demo`` as a subprocess on free ports, headless Chromium (Playwright).

Browser tests are marked ``@pytest.mark.browser``; they need Debian's ``/usr/bin/chromium`` and
the ``playwright`` package (no browser download: Playwright drives the system Chromium).
"""

from __future__ import annotations

import os
import re
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from vdamp_dash.bench.dash import (  # the bench's browser and demo set-up
    CHROMIUM,
    CHROMIUM_ARGS,
    start_dashboard_process,
    stop_process,
)
from vdamp_dash.live.zenoh_conf import free_tcp_endpoint, free_tcp_port


@pytest.fixture(autouse=True)
def _restore_vdamp_logging() -> Iterator[None]:
    """Undo what a command run in-process (``cli.main([...])``) did to the ``vdamp`` logger.

    ``service.setup_logging`` gives that logger a stderr handler and stops it propagating, as a
    command should; left in place, a later test's ``caplog`` (on the root logger) sees nothing
    from ``vdamp.*`` and the handler writes to a capture stream pytest has closed.
    """
    import logging

    logger = logging.getLogger("vdamp")
    saved = (list(logger.handlers), logger.propagate, logger.level)
    yield
    logger.handlers[:] = saved[0]
    logger.propagate, logger.level = saved[1], saved[2]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist (``-n N --dist loadgroup``, what ``scripts/test.sh`` runs), the tests
    of a module sharing a module-scoped fixture (a demo process, a recording made once) run on
    one worker, so that the fixture is made once; the other tests go to whichever worker is
    free. The tests that drive a browser (marked ``browser``) all run on one worker, one tab
    at a time: a software-rendered tab of the demo takes 1.3-1.6 cores, and three at once (one
    per worker) starved each other on a loaded 2-core CI machine. (Without pytest-xdist, for
    example ``-p no:xdist``, there are no groups, and no mark it does not know.)"""
    if not config.pluginmanager.hasplugin("xdist"):
        return
    for item in items:
        if item.get_closest_marker("browser") is not None:
            item.add_marker(pytest.mark.xdist_group("browser"))
            continue
        defs = getattr(item, "_fixtureinfo", None)
        if defs is None:
            continue
        if any(
            fixturedefs[-1].scope in ("module", "package", "class")
            for fixturedefs in defs.name2fixturedefs.values()
        ):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


def _printable(text: str) -> str:
    """``text`` with lone surrogates (a JSON ``"\\ud800"`` escape decoded) written as escapes."""
    return text.encode("utf-8", "backslashreplace").decode("utf-8")


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """A test's captured output or failure holding a lone surrogate (the tests of refused
    changes naming ``"\\ud800"`` log it) is kept with the surrogate escaped: pytest-xdist
    sends reports from its workers as UTF-8, which a lone surrogate breaks (an INTERNALERROR
    that ends the run)."""
    report = yield
    report.sections = [(title, _printable(text)) for title, text in report.sections]
    if report.longrepr is not None:
        try:
            str(report.longrepr).encode("utf-8")
        except UnicodeEncodeError:
            report.longrepr = _printable(str(report.longrepr))
    return report


@dataclass
class Demo:
    """A running ``vdamp demo``: its URL, its Zenoh endpoint and its output so far."""

    proc: subprocess.Popen
    url: str
    endpoint: str
    port: int
    recordings: Path
    output: list[str] = field(default_factory=list)

    def text(self) -> str:
        return "".join(self.output)


def start_demo(tmp: Path, *extra: str, device: str = "rig1") -> Demo:
    """Start ``vdamp demo`` on free ports (multicast off) and wait for its URL."""
    port = free_tcp_port()
    endpoint = free_tcp_endpoint()
    recordings = tmp / "recordings"
    args = [
        "--device", device,
        "--port", str(port),
        "--no-multicast",
        "--listen", endpoint,
        "--recordings", str(recordings),
        *extra,
    ]  # fmt: skip
    proc, url, output = start_dashboard_process("demo", args)
    return Demo(proc, url, endpoint, port, recordings, output)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Demo]:
    """One ``vdamp demo`` for the tests of a module; its output is left in its folder
    (``demo.log``, under pytest's basetemp) for a failure to be looked into."""
    tmp = tmp_path_factory.mktemp("demo")
    d = start_demo(tmp)
    try:
        yield d
    finally:
        stop_process(d.proc)
        (tmp / "demo.log").write_text(d.text())


@pytest.fixture(scope="session")
def browser():
    """Headless Chromium from /usr/bin/chromium, driven by Playwright."""
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"{CHROMIUM} is not installed")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


def open_page(browser, url: str, width: int = 1280, height: int = 900, on_websocket=None):
    """A new tab on ``url`` with every request off 127.0.0.1 refused (no network in tests);
    ``on_websocket(ws)`` is called with the page's websocket (Playwright's) as it opens."""
    page = browser.new_page(viewport={"width": width, "height": height})
    if on_websocket is not None:
        page.on("websocket", on_websocket)
    page.route(re.compile(r"^(?!https?://(127\.0\.0\.1|localhost)[:/]).*"), lambda r: r.abort())
    page.set_default_timeout(60_000)
    page.goto(url)
    return page


@pytest.fixture
def page(browser, demo: Demo):
    """A tab on the module's demo, with its charts drawn."""
    p = open_page(browser, demo.url)
    p.wait_for_function("document.querySelectorAll('.uplot canvas').length >= 6", timeout=60_000)
    try:
        yield p
    finally:
        p.close()


def wait_until(predicate, timeout: float = 30.0, interval: float = 0.05, what: str = "condition"):
    """Poll ``predicate()`` until it is truthy (returned) or fail after ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png(path):
    """``path`` is a PNG that matplotlib reads back as an image of some size; returns it."""
    from matplotlib.image import imread

    with open(path, "rb") as fh:
        assert fh.read(8) == PNG_SIGNATURE, path
    image = imread(path)
    assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100, image.shape
    return image
