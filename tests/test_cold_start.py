"""``vdamp demo``'s first start on a machine with no JIT cache (an empty ``NUMBA_CACHE_DIR``).

The estimator's and the charts' numba kernels take seconds to compile. Compiled on the first
sample (the estimator) or at a page's first chart, they held the interpreter's lock that long,
and the simulator, in the same process, skipped the seconds of samples it had missed
(``vdamp.sim WARNING 4402 ms behind: skipped 4403 samples``). They are compiled before the
simulator's clock starts now.

What is checked is the start-up, not the machine's speed: the demo runs at 100 Hz, which a loaded
2-core machine keeps up with, while a compilation on the clock (seconds) would still be more than
the simulator's one second of catching up (``MAX_BEHIND``) and make it skip; and the numba cache
folder shows that nothing was compiled once the clock had started.
"""

from __future__ import annotations

import threading
from pathlib import Path

import pytest
import zenoh

from tests.conftest import open_page, wait_until
from vdamp_dash import wire
from vdamp_dash.bench.dash import start_dashboard_process, stop_process
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

#: at this rate the simulator keeps up on a loaded machine; a compilation on its clock does not
RATE = 100
#: the kernels the live paths call (numba names their cache files after the function)
KERNELS = ("_rls_block", "_minmax_buckets")
#: how long the services may take to start, compiling (s)
START_S = 180.0


def _cache_files(folder: Path) -> dict[str, tuple[int, int]]:
    """numba's index (``.nbi``) and code (``.nbc``) files under ``folder``: name -> (size,
    mtime): a kernel compiled adds a code file and rewrites its index."""
    return {
        str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in folder.rglob("*")
        if p.suffix in (".nbi", ".nbc")
    }


class _Demo:
    """``vdamp demo`` at :data:`RATE` connected to the test's session, its output collected;
    made once it has printed its URL (which a cold start prints after compiling)."""

    def __init__(self, tmp: Path, cache: Path, endpoint: str) -> None:
        args = [
            "--rate", str(RATE),
            "--max-points", "100",  # the charts decimate (the kernel) from 1 s of samples on
            "--port", "0",
            "--no-multicast",
            "--connect", endpoint,
            "--listen", free_tcp_endpoint(),
            "--recordings", str(tmp / "recordings"),
            "--log-level", "info",
        ]  # fmt: skip
        self.proc, self.url, self.lines = start_dashboard_process(
            "demo", args, START_S, env={"NUMBA_CACHE_DIR": str(cache)}
        )

    def text(self) -> str:
        return "".join(self.lines)

    def index(self, fragment: str) -> int:
        """The number of the first output line that holds ``fragment``."""
        found = [i for i, s in enumerate(self.lines) if fragment in s]
        assert found, f"no line with {fragment!r} in:\n{self.text()}"
        return found[0]


@pytest.mark.browser
def test_a_cold_demo_compiles_before_its_clock_and_skips_no_sample(tmp_path: Path, browser):
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    endpoint = free_tcp_endpoint()
    seqs: list[int] = []
    at_first: list[dict[str, tuple[int, int]]] = []
    lock = threading.Lock()

    sim_counts: list[dict[str, int]] = []

    def on_status(s: zenoh.Sample) -> None:
        _, _, msg = wire.decode_message(str(s.key_expr), s.payload.to_bytes())
        if msg.service == "sim":
            sim_counts.append(dict(msg.counts))

    def on_sample(s: zenoh.Sample) -> None:
        _, _, msg = wire.decode_message(str(s.key_expr), s.payload.to_bytes())
        with lock:
            if not seqs:  # what numba had on disk when the simulator's clock had started
                at_first.append(_cache_files(cache))
            seqs.append(msg.seq)

    # The demo joins this session (--connect) once it has compiled, so this subscriber is
    # there before the simulator's first sample.
    with (
        zenoh.open(test_config(listen=endpoint)) as session,
        session.declare_subscriber(wire.sample_key("rig1"), on_sample),
        session.declare_subscriber(wire.status_key("rig1"), on_status),
    ):
        demo = _Demo(tmp_path, cache, endpoint)
        try:
            page = open_page(browser, demo.url)
            try:
                page.wait_for_function(
                    "document.querySelectorAll('.uplot canvas').length >= 6", timeout=60_000
                )
                # 4 s of samples with the page open: its charts decimate (more than 100 points
                # in the window), the estimator has long answered
                wait_until(lambda: len(seqs) >= 4 * RATE, 120, what="4 s of samples")
                page.wait_for_timeout(1000)
            finally:
                page.close()
        finally:
            stop_process(demo.proc)
    out = demo.text()
    assert demo.proc.returncode == 0, out

    # the first sample published is seq 0, and the simulator skipped none: its own count (the
    # samples it publishes go out with DROP, so that a stalled subscriber never holds its loop:
    # on a loaded machine the transport may drop one, which the seq gaps here would show)
    assert seqs[0] == 0
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False)), seqs
    assert sim_counts and all(c.get("dropped", 0) == 0 for c in sim_counts), sim_counts
    assert sim_counts[-1]["published"] >= 4 * RATE, sim_counts[-1]
    assert "behind: skipped" not in out, out
    assert "WARNING" not in out and "ERROR" not in out, out

    # both kernels were on disk when the first sample came, and nothing was compiled after
    first_files = at_first[0]
    for kernel in KERNELS:
        assert any(kernel in name and name.endswith(".nbc") for name in first_files), first_files
    assert _cache_files(cache) == first_files
    # compiled (the cache was empty), before the simulator started, and said so once at most
    compiled = demo.index("vdamp.startup INFO compiled the estimator and the charts in")
    assert compiled < demo.index("vdamp.sim INFO device rig1: 1 joint(s) at 100 Hz"), out
    assert out.count("getting the estimator and the charts ready") <= 1, out

    # a second start loads the kernels from the cache: nothing compiled again
    again = _Demo(tmp_path, cache, free_tcp_endpoint())
    stop_process(again.proc)
    assert "loaded the estimator and the charts from numba's cache" in again.text(), again.text()
    assert _cache_files(cache) == first_files
