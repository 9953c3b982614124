#!/usr/bin/env python3
"""Screenshot of the dashboard for the docs: ``python scripts/screenshot.py [--out docs/dashboard.png]``.

Starts ``vdamp demo`` (simulator, estimator, dashboard) on free ports with multicast scouting
off, lets it run until the chart window is full, opens the page in headless Chromium
(``/usr/bin/chromium`` driven by Playwright) and saves a PNG. The eq. 31 reference of the paper
makes the damping chart interesting.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from vdamp_dash.bench.dash import (  # noqa: E402
    CHROMIUM,
    CHROMIUM_ARGS,
    DEMO_START_S,
    start_dashboard_process,
    stop_process,
)
from vdamp_dash.live.zenoh_conf import free_tcp_endpoint, free_tcp_port  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "dashboard.png"))
    parser.add_argument("--wait", type=float, default=30.0, help="seconds of data first (30)")
    parser.add_argument("--window", type=float, default=20.0, help="chart window, s (20)")
    parser.add_argument("--size", default="1680x1180", help="page size WxH (1680x1180)")
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.size.lower().split("x"))

    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory() as tmp:
        demo_args = ["--port", str(free_tcp_port()), "--no-multicast", "--listen"]
        demo_args += [free_tcp_endpoint(), "--recordings", str(Path(tmp) / "recordings")]
        proc, url, _ = start_dashboard_process(
            "demo", [*demo_args, "--window", str(args.window)], DEMO_START_S
        )
        try:
            started = time.monotonic()
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": width, "height": height})
                page.route(re.compile(r"^(?!https?://127\.0\.0\.1[:/]).*"), lambda r: r.abort())
                page.set_default_timeout(120_000)
                page.goto(url)
                page.wait_for_function("document.querySelectorAll('.uplot canvas').length >= 6")
                page.get_by_text("NRMSE").first.wait_for()
                left = args.wait - (time.monotonic() - started)
                if left > 0:
                    page.wait_for_timeout(left * 1000)
                # the "software WebGL" notice of a GPU-less browser is not part of the page
                for button in page.locator(".mantine-Notification-root button").all():
                    button.click(force=True)
                page.mouse.move(width // 2, height - 5)  # no hover effects
                page.wait_for_timeout(1500)
                out = Path(args.out)
                out.parent.mkdir(parents=True, exist_ok=True)
                page.screenshot(path=str(out), timeout=120_000)
                browser.close()
        finally:
            stop_process(proc)
    print(f"saved {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
