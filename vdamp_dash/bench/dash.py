"""``vdamp bench dash``: ``vdamp demo`` at 1 kHz with one browser tab; its CPU and refresh rate.

The demo (simulator, estimator and dashboard in one process) runs as a subprocess on free ports
with multicast scouting off; a headless Chromium (``/usr/bin/chromium``, driven by Playwright)
opens its page. After a warm-up, over ``--duration`` s:

- **demo CPU**: user + system time of the demo process from ``/proc/PID/stat``, in % of one
  core; the budget is 50 %. The demo's threads are listed by name from ``/proc/PID/task``
  (Python threads carry their ``threading`` names on Linux only from Python 3.14, so the
  Python threads show as one group);
- **chart refreshes shown**: the page's animation frames in which a chart had changed since
  the frame before, per second: what a person looking at the page sees refresh; the budget is
  20 Hz. An init script counts uPlot's redraws (``clearRect`` on ``.uplot`` canvases) and,
  in a ``requestAnimationFrame`` loop, every frame and each frame that follows a redraw.
  Several redraws between two frames show as one;
- also: the animation frames, uPlot redraws per chart, and the WebSocket frames received by
  the page that carry new uPlot data (Playwright's ``framereceived``, each frame decoded:
  viser's zstd + msgpack wire format), all per second, and the bytes of all the frames the
  page received (as sent: compressed), in kB/s: what one tab takes of the network.
  Without a GPU, Chromium renders WebGL in software, and viser redraws the 3D view after every
  batch of messages; on a small machine that is what limits the page's frame rate
  (``--hide-3d`` hides the 3D canvas to show it).

Each second of the run is sampled too (the demo's and Chromium's CPU, the refreshes shown and
the frames) and drawn into ``--out``/dash.png, so a dip (a slow second of the host, a stall of
the page) is told apart from a rate that is low all along.

The machine's load average is printed too: other processes on the same cores change every
figure. So is the **machine's speed** before and after the run: the time of a fixed pure-Python
loop (best of 5, the machine otherwise idle). On a virtual machine the host may give the same
cores less time for a while, and then the demo's CPU and the page's frame rate change with it.
The loop is one sign of that, not a full one: the demo's own CPU for the same work is another
(docs/dashboard.md, Performance, has the build VM's figures).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from vdamp_dash.dashboard.web_flags import URL_LINE, WINDOW_S
from vdamp_dash.live.zenoh_conf import free_tcp_endpoint, free_tcp_port

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)
CPU_BUDGET = 50.0
REFRESH_BUDGET = 20.0

#: counts uPlot redraws in the page (uPlot clears its canvas at every redraw)
_COUNT_REDRAWS = """
window.__vdampRedraws = 0;
const clear = CanvasRenderingContext2D.prototype.clearRect;
CanvasRenderingContext2D.prototype.clearRect = function (...args) {
  const c = this.canvas;
  if (c && c.closest && c.closest('.uplot')) window.__vdampRedraws++;
  return clear.apply(this, args);
};
// every animation frame, and those that show a chart changed since the frame before
window.__vdampFrames = 0;
window.__vdampChartFrames = 0;
let __vdampSeen = 0;
function __vdampFrame() {
  window.__vdampFrames++;
  if (window.__vdampRedraws !== __vdampSeen) {
    __vdampSeen = window.__vdampRedraws;
    window.__vdampChartFrames++;
  }
  requestAnimationFrame(__vdampFrame);
}
requestAnimationFrame(__vdampFrame);
"""
_COUNTERS = "[window.__vdampRedraws, window.__vdampFrames, window.__vdampChartFrames]"


def add_dash_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=20.0, help="measured seconds (20)")
    parser.add_argument("--warmup", type=float, default=8.0, help="seconds before measuring (8)")
    parser.add_argument("--rate", type=float, default=1000.0, help="sample rate, Hz (1000)")
    parser.add_argument("--joints", type=int, default=1, help="joints of the simulated rig (1)")
    parser.add_argument(
        "--window", type=float, default=WINDOW_S, help=f"chart window, s ({WINDOW_S:g})"
    )
    parser.add_argument("--refresh", type=float, default=None, help="dashboard refresh, Hz")
    parser.add_argument("--max-points", type=int, default=None, help="points per series")
    parser.add_argument("--scene-hz", type=float, default=None, help="3D view updates per second")
    parser.add_argument("--viewport", default="1600x1000", help="browser size WxH (1600x1000)")
    parser.add_argument(
        "--hide-3d", action="store_true", help="hide the 3D view in the page (a diagnosis)"
    )
    parser.add_argument("--no-browser", action="store_true", help="no tab: the demo's CPU alone")
    parser.add_argument(
        "--browser-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="one more Chromium command-line flag (repeatable), e.g. --browser-arg=--use-angle=swiftshader",
    )
    parser.add_argument(
        "--out",
        default="out/bench-dash",
        metavar="DIR",
        help="folder for the figure (dash.png: each second of the run; default out/bench-dash)",
    )
    parser.add_argument(
        "--url-query",
        default="",
        metavar="Q",
        help="a query added to the page's address, e.g. fixedDpr=0.5 (viser's 3D view drawn "
        "at half the resolution)",
    )


def _cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _threads(pid: int) -> dict[str, float]:
    out: Counter[str] = Counter()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        name = re.sub(r"[-_]\d+$", "", name) or name  # zenoh's rx-0, rx-1, ...: one group
        out[name] += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    return dict(out)


def cpu_probe_ms() -> float:
    """The machine's speed: ms for one fixed pure-Python loop, the best of 5 (more: slower)."""
    best = math.inf
    for _ in range(5):
        t = time.perf_counter()
        s = 0
        for i in range(1_000_000):
            s += i * i
        best = min(best, time.perf_counter() - t)
    return 1000.0 * best


def _chromium_cpu() -> float:
    total = 0.0
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/comm") as f:
                if "chrom" not in f.read():
                    continue
            total += _cpu_seconds(int(pid))
        except OSError:
            continue
    return total


def _plot_update(payload: Any) -> bool:
    """Whether a viser WebSocket frame carries new uPlot data."""
    if not isinstance(payload, bytes | bytearray) or len(payload) < 16:
        return False
    import msgspec
    import zstandard

    n = int.from_bytes(payload[0:8], "little")
    m = int.from_bytes(payload[8:16], "little")
    try:
        inner = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + m], max_output_size=n)
        messages = msgspec.msgpack.decode(inner).get("messages", ())
    except Exception:
        return False
    for msg in messages:
        if isinstance(msg, dict) and "data" in (msg.get("updates") or {}):
            return True
    return False


@dataclass
class Result:
    cpu: float
    threads: dict[str, float]
    load: tuple[float, float, float]
    frames_hz: float = float("nan")
    plot_hz: float = float("nan")
    redraws_hz: float = float("nan")
    raf_hz: float = float("nan")
    shown_hz: float = float("nan")
    chromium_cpu: float = float("nan")
    ws_kbytes_s: float = float("nan")
    probe_ms: tuple[float, float] = (float("nan"), float("nan"))
    timeline: Timeline | None = None


@dataclass
class Timeline:
    """The run second by second: ``t`` the end of each interval (s since measuring began),
    and each rate over that interval (NaN where not measured: no tab)."""

    t: list[float]
    cpu: list[float]  # demo, % of one core
    chromium_cpu: list[float]  # % of one core
    shown_hz: list[float]
    raf_hz: list[float]

    @classmethod
    def empty(cls) -> Timeline:
        return cls([], [], [], [], [])


def _start_demo(args: argparse.Namespace, folder: str) -> tuple[subprocess.Popen, str]:
    demo_args = [
        "--port", str(free_tcp_port()),
        "--no-multicast",
        "--listen", free_tcp_endpoint(),
        "--rate", str(args.rate),
        "--joints", str(args.joints),
        "--window", str(args.window),
        "--recordings", folder,
    ]  # fmt: skip
    if args.refresh is not None:
        demo_args += ["--refresh", str(args.refresh)]
    if args.max_points is not None:
        demo_args += ["--max-points", str(args.max_points)]
    if args.scene_hz is not None:
        demo_args += ["--scene-hz", str(args.scene_hz)]
    proc, url, _ = start_dashboard_process("demo", demo_args)
    return proc, url


#: how long a demo or dashboard may take to print its URL: the first start on a machine compiles
#: the numba kernels (the cold-start test allows as much)
DEMO_START_S = 180.0


def start_dashboard_process(
    command: str,
    args: Sequence[str],
    timeout: float = DEMO_START_S,
    env: Mapping[str, str] | None = None,
) -> tuple[subprocess.Popen, str, list[str]]:
    """``vdamp COMMAND ARGS`` (``demo``, ``dash``, ``ros-bridge --dash``) as a subprocess of
    this Python, unbuffered, with ``env`` added to this process's environment; waits up to
    ``timeout`` s for the line with its page's URL (:data:`URL_LINE`). Returns the process, the
    URL and its output, which a thread goes on appending to. If it did not start (or stopped),
    it is stopped and :class:`RuntimeError` says what it printed. (The tests start theirs with
    it.)"""
    cmd = [sys.executable, "-m", "vdamp_dash.cli", command, *args]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env={**os.environ, **(env or {}), "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip
    url = re.compile(re.escape(URL_LINE[command]) + r"(http://\S+)")
    lines: list[str] = []
    found = threading.Event()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            if url.search(line):
                found.set()
        found.set()

    threading.Thread(target=pump, daemon=True).start()
    found.wait(timeout)
    m = url.search("".join(lines))
    if m is None or proc.poll() is not None:
        stop_process(proc)
        raise RuntimeError(f"vdamp {command} did not start:\n" + "".join(lines))
    return proc, m.group(1), lines


def stop_process(proc: subprocess.Popen) -> None:
    """SIGINT (what Ctrl-C sends), then SIGKILL if it has not stopped within 15 s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _measure(
    proc: subprocess.Popen, seconds: float, page_counters: Callable[[], list[int]] | None = None
) -> tuple[float, dict[str, float], Timeline]:
    """The demo's CPU and its threads' over ``seconds``, and a :class:`Timeline` sampled every
    second (with ``page_counters``, the page's counters :data:`_COUNTERS`, read each second)."""
    line = Timeline.empty()
    c0, th0, t0 = _cpu_seconds(proc.pid), _threads(proc.pid), time.monotonic()
    prev = (
        t0,
        c0,
        _chromium_cpu() if page_counters else math.nan,
        page_counters and page_counters(),
    )
    while (left := t0 + seconds - time.monotonic()) > 0:
        time.sleep(min(1.0, left))
        now, c = time.monotonic(), _cpu_seconds(proc.pid)
        g = _chromium_cpu() if page_counters else math.nan
        counters = page_counters and page_counters()
        dt = now - prev[0]
        line.t.append(now - t0)
        line.cpu.append(100.0 * (c - prev[1]) / dt)
        line.chromium_cpu.append(100.0 * (g - prev[2]) / dt)
        if counters and prev[3]:
            line.raf_hz.append((counters[1] - prev[3][1]) / dt)
            line.shown_hz.append((counters[2] - prev[3][2]) / dt)
        else:
            line.raf_hz.append(math.nan)
            line.shown_hz.append(math.nan)
        prev = (now, c, g, counters)
    c1, th1, dt = _cpu_seconds(proc.pid), _threads(proc.pid), time.monotonic() - t0
    threads = {k: 100.0 * (v - th0.get(k, 0.0)) / dt for k, v in th1.items()}
    return 100.0 * (c1 - c0) / dt, threads, line


def _with_browser(args: argparse.Namespace, proc: subprocess.Popen, url: str) -> Result:
    from playwright.sync_api import sync_playwright

    width, height = (int(v) for v in args.viewport.lower().split("x"))
    frames = {"all": 0, "plot": 0, "bytes": 0}

    def on_ws(ws: Any) -> None:
        def on_frame(payload: Any) -> None:
            frames["all"] += 1
            frames["bytes"] += len(payload)
            if _plot_update(payload):
                frames["plot"] += 1

        ws.on("framereceived", on_frame)

    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=CHROMIUM, args=[*CHROMIUM_ARGS, *args.browser_arg]
        )
        try:
            page = browser.new_page(viewport={"width": width, "height": height})
            page.add_init_script(_COUNT_REDRAWS)
            page.route(re.compile(r"^(?!https?://127\.0\.0\.1[:/]).*"), lambda r: r.abort())
            page.on("websocket", on_ws)
            page.goto(f"{url.rstrip('/')}/?{args.url_query}" if args.url_query else url)
            page.wait_for_function(
                "document.querySelectorAll('.uplot').length >= 6", timeout=120_000
            )
            if args.hide_3d:
                page.add_style_tag(content="canvas:not(.uplot canvas) { display: none !important }")
            page.wait_for_timeout(args.warmup * 1000)
            c0, f0 = page.evaluate(_COUNTERS), dict(frames)
            g0, t0 = _chromium_cpu(), time.monotonic()
            cpu, threads, line = _measure(proc, args.duration, lambda: page.evaluate(_COUNTERS))
            dt = time.monotonic() - t0
            g1 = _chromium_cpu()
            c1, f1 = page.evaluate(_COUNTERS), dict(frames)
            charts = page.evaluate("document.querySelectorAll('.uplot').length") or 1
        finally:
            browser.close()
    return Result(
        cpu=cpu,
        threads=threads,
        load=os.getloadavg(),
        frames_hz=(f1["all"] - f0["all"]) / dt,
        plot_hz=(f1["plot"] - f0["plot"]) / dt,
        redraws_hz=(c1[0] - c0[0]) / dt / charts,
        raf_hz=(c1[1] - c0[1]) / dt,
        shown_hz=(c1[2] - c0[2]) / dt,
        chromium_cpu=100.0 * (g1 - g0) / dt,
        ws_kbytes_s=(f1["bytes"] - f0["bytes"]) / dt / 1000.0,
        timeline=line,
    )


def run_dash(args: argparse.Namespace) -> int:
    if not args.no_browser and not os.path.exists(CHROMIUM):
        print(f"vdamp bench dash: {CHROMIUM} is not installed (or use --no-browser)")
        return 2
    from vdamp_dash.figures import out_folder_problem

    if problem := out_folder_problem(args.out):
        print(f"vdamp bench dash: {problem}")
        return 2
    probe_before = cpu_probe_ms()
    folder = tempfile.mkdtemp(prefix="vdamp-bench-dash-")
    proc, url = _start_demo(args, folder)
    try:
        if args.no_browser:
            time.sleep(args.warmup)
            cpu, threads, line = _measure(proc, args.duration)
            res = Result(cpu=cpu, threads=threads, load=os.getloadavg(), timeline=line)
        else:
            res = _with_browser(args, proc, url)
    finally:
        stop_process(proc)
        shutil.rmtree(folder, ignore_errors=True)
    res.probe_ms = (probe_before, cpu_probe_ms())
    status = _report(args, res)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "results.json"), "w") as fh:
        json.dump(results_of(args, res), fh, indent=2)
    if res.timeline is not None and res.timeline.t:
        path = plot_timeline(res, os.path.join(args.out, "dash.png"), _title(args))
        print(f"\nfigure: {path}")
    return status


def _title(args: argparse.Namespace) -> str:
    tab = "no tab" if args.no_browser else f"one tab {args.viewport}"
    hide = ", 3D hidden" if args.hide_3d else ""
    if args.scene_hz is not None:
        hide += f", 3D view {args.scene_hz:g} Hz"
    if args.browser_arg and not args.no_browser:
        hide += f", Chromium also {' '.join(args.browser_arg)}"
    if args.url_query and not args.no_browser:
        hide += f", page ?{args.url_query}"
    return (
        f"vdamp bench dash: demo at {args.rate:g} Hz, {args.joints} joint(s), window "
        f"{args.window:g} s, {tab}{hide}; {args.duration:g} s measured after {args.warmup:g} s"
    )


def results_of(args: argparse.Namespace, r: Result) -> dict[str, Any]:
    """The run as ``results.json`` holds it, and :func:`render_dash` reads it."""
    d = asdict(r)
    d.update(bench="dash", title=_title(args), browser=not args.no_browser, cores=os.cpu_count())
    return d


def render_dash(results: dict[str, Any]) -> str:
    """The table ``vdamp bench dash`` prints, from its ``results.json``."""
    ok_cpu = results["cpu"] <= CPU_BUDGET
    ok_refresh = not results["browser"] or results["shown_hz"] >= REFRESH_BUDGET
    lines = ["", results["title"]]

    def row(name: str, value: str, budget: str = "", verdict: str = "") -> None:
        lines.append(f"| {name:<44} | {value:>14} | {budget:>8} | {verdict:<4} |")

    lines.append(f"| {'measure':<44} | {'value':>14} | {'budget':>8} | ok   |")
    lines.append(f"|{'-' * 46}|{'-' * 16}|{'-' * 10}|------|")
    row("demo CPU (% of one core)", f"{results['cpu']:.1f}", f"<= {CPU_BUDGET:g}",
        "yes" if ok_cpu else "NO")  # fmt: skip
    for name, value in sorted(results["threads"].items(), key=lambda kv: -kv[1]):
        if value >= 0.5:
            row(f"  thread {name}", f"{value:.1f}")
    if results["browser"]:
        row("chart refreshes shown by the page (Hz)", f"{results['shown_hz']:.1f}",
            f">= {REFRESH_BUDGET:g}", "yes" if ok_refresh else "NO")  # fmt: skip
        row("  page animation frames (Hz)", f"{results['raf_hz']:.1f}")
        row("  uPlot redraws in the page (Hz, per chart)", f"{results['redraws_hz']:.1f}")
        row("  plot updates received by the page (Hz)", f"{results['plot_hz']:.1f}")
        row("  WebSocket frames received (Hz)", f"{results['frames_hz']:.1f}")
        row("  WebSocket data received (kB/s, compressed)", f"{results['ws_kbytes_s']:.0f}")
        row("  headless Chromium CPU (% of one core)", f"{results['chromium_cpu']:.1f}")
    row("machine load average (1, 5, 15 min)", " ".join(f"{x:.1f}" for x in results["load"]))
    row("cores", str(results["cores"]))
    row("machine speed: a fixed loop, ms (before, after)",
        " ".join(f"{x:.0f}" for x in results["probe_ms"]))  # fmt: skip
    return "\n".join(lines)


def _report(args: argparse.Namespace, r: Result) -> int:
    """Print the table; 0 if both budgets are met."""
    print(render_dash(results_of(args, r)))
    ok_refresh = args.no_browser or r.shown_hz >= REFRESH_BUDGET
    return 0 if r.cpu <= CPU_BUDGET and ok_refresh else 1


def plot_timeline(r: Result, path: str, title: str = "vdamp bench dash") -> str:
    """Draw the run second by second (:func:`timeline_figure`) into the PNG ``path``."""
    from vdamp_dash.figures import save_png

    return save_png(timeline_figure(r, title), path)


def timeline_figure(r: Result, title: str = "vdamp bench dash") -> Any:
    """The matplotlib figure of the run second by second.

    Top: the chart refreshes shown by the page and its animation frames per second, with the
    budget (>= 20) and the run's mean. Bottom: the demo's CPU (budget <= 50 %) and headless
    Chromium's, in % of one core. Without a tab, the bottom panel only.
    """
    from vdamp_dash.figures import pyplot

    plt = pyplot()
    line = r.timeline
    assert line is not None
    browser = any(math.isfinite(v) for v in line.shown_hz)
    fig, axes = plt.subplots(2 if browser else 1, 1, figsize=(9, 6 if browser else 3.2),
                             sharex=True, squeeze=False)  # fmt: skip
    axes = axes[:, 0]
    if browser:
        ax = axes[0]
        ax.plot(
            line.t,
            line.shown_hz,
            "o-",
            ms=3,
            label=f"chart refreshes shown (mean {r.shown_hz:.1f})",
        )
        ax.plot(line.t, line.raf_hz, "s-", ms=2, lw=0.8, alpha=0.6,
                label=f"page animation frames (mean {r.raf_hz:.1f})")  # fmt: skip
        ax.axhline(REFRESH_BUDGET, color="r", ls="--", lw=1, label=f"budget >= {REFRESH_BUDGET:g}")
        ax.set_ylabel("per second")
        ax.set_ylim(bottom=0)
        ax.legend(loc="lower right", fontsize=8)
        ax.grid(alpha=0.3)
    ax = axes[-1]
    ax.plot(line.t, line.cpu, "o-", ms=3, label=f"demo (mean {r.cpu:.1f} %)")
    if browser:
        ax.plot(line.t, line.chromium_cpu, "s-", ms=2, lw=0.8, alpha=0.6,
                label=f"headless Chromium (mean {r.chromium_cpu:.0f} %)")  # fmt: skip
    ax.axhline(CPU_BUDGET, color="r", ls="--", lw=1, label=f"demo budget <= {CPU_BUDGET:g} %")
    ax.set_ylabel("CPU, % of one core")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("s since measuring began")
    ax.legend(loc="center right", fontsize=8)
    ax.grid(alpha=0.3)
    axes[0].set_title(title, fontsize=9)
    return fig
