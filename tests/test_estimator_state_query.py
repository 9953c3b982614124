"""The recorder gets the estimator's state through a router, recording after recording, while
a subscriber of ``vdamp/**`` has stopped reading (issue 19).

Real processes on loopback: ``vdamp router`` on a free port, ``vdamp sim`` and ``vdamp
estimator`` as its clients, a third client subscribed to ``vdamp/**`` and stopped with SIGSTOP
(a frozen dashboard, a laptop put to sleep), and :class:`Recorder` in this process, started and
stopped again and again. The estimator used to publish its estimates with ``BLOCK``, from
Zenoh's receiving thread: once the stopped subscriber's queues were full, the router waited for
room before it took the next estimate, the estimator's ``put`` waited on the router, and the
state query, which arrives on the same link behind the samples, was not read until the
router gave up on the stopped client (zenoh's ``wait_before_close``, 5 s by default, more than
the recorder's 0.5 s). The router and the estimator here wait 120 s before giving up, so that
the reply's timeout can be generous and the stall still shows.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import zenoh

from tests.conftest import wait_until
from vdamp_dash import wire
from vdamp_dash.live.zenoh_conf import free_tcp_port
from vdamp_dash.recorder import Recorder
from vdamp_dash.zenoh_conf import make_config

pytestmark = pytest.mark.slow

TIMEOUT = 60.0
#: how long each recording waits for the estimator's state (generous for a loaded machine)
REPLY_TIMEOUT_S = 10.0
#: samples (of 16 joints) the test receives after the subscriber is stopped, while recording: a
#: few times what fills the stopped client's queues and socket buffers
SAMPLES_AFTER_STOP = 8000
DEVICE = "sq1"
#: the router's and the estimator's: wait this long (µs) for room for a BLOCK message
SLOW_GIVE_UP = {
    "transport": {
        "link": {"tx": {"queue": {"congestion_control": {"block": {"wait_before_close": 120e6}}}}}
    }
}

_READER = (
    "import sys, time, zenoh\n"
    "from vdamp_dash.zenoh_conf import make_config\n"
    "s = zenoh.open(make_config(mode='client', connect=[sys.argv[1]], multicast=False))\n"
    "sub = s.declare_subscriber('vdamp/**', lambda x: None)\n"
    "print('ready', flush=True)\n"
    "time.sleep(600)\n"
)


def _vdamp(*args: str, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "vdamp_dash.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=log.open("wb"),
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _open(conf: zenoh.Config) -> zenoh.Session:
    """A client session, retried while the router starts."""
    box: list[zenoh.Session] = []

    def attempt() -> bool:
        try:
            box.append(zenoh.open(conf))
            return True
        except zenoh.ZError:
            return False

    wait_until(attempt, TIMEOUT, interval=0.2, what="the router")
    return box[0]


def test_a_stopped_subscriber_does_not_keep_the_state_from_the_recorder(tmp_path):
    slow = tmp_path / "slow-give-up.json5"
    slow.write_text(json.dumps(SLOW_GIVE_UP))
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    client = ["--mode", "client", "--connect", ep, "--no-multicast"]
    procs = [
        _vdamp(
            "router", "--listen", ep, "--no-multicast", "--zenoh-config", str(slow),
            log=tmp_path / "router.log",
        )
    ]  # fmt: skip
    reader: subprocess.Popen | None = None
    try:
        session = _open(make_config(mode="client", connect=[ep], multicast=False))
        lock = threading.Lock()
        counts = {"sample": 0, "estimate": 0}

        def on(sample: zenoh.Sample) -> None:
            kind = str(sample.key_expr).rsplit("/", 1)[-1]
            with lock:
                if kind in counts:
                    counts[kind] += 1

        def count(kind: str) -> int:
            with lock:
                return counts[kind]

        with session:
            session.declare_subscriber(f"{wire.PREFIX}/{DEVICE}/*", on)
            procs.append(
                _vdamp(
                    "sim", "--device", DEVICE, "--joints", "16", "--rate", "500", *client,
                    log=tmp_path / "sim.log",
                )
            )  # fmt: skip
            procs.append(
                _vdamp("estimator", "--zenoh-config", str(slow), *client, log=tmp_path / "e.log")
            )
            reader = subprocess.Popen(
                [sys.executable, "-c", _READER, ep], stdout=subprocess.PIPE, text=True
            )
            assert reader.stdout is not None and reader.stdout.readline().strip() == "ready"
            wait_until(lambda: count("estimate") > 100, TIMEOUT, what="estimates")

            def record(i: int) -> list[str]:
                with Recorder(
                    session, tmp_path / "recs", devices=[DEVICE], state_timeout_s=REPLY_TIMEOUT_S,
                    path=tmp_path / f"r{i}.mcap",
                ) as rec:  # fmt: skip
                    return sorted(rec.states)

            assert record(0) == [DEVICE]  # the first recording, all subscribers reading
            reader.send_signal(signal.SIGSTOP)
            start = count("sample")
            i = 1
            while count("sample") < start + SAMPLES_AFTER_STOP:
                got = record(i)
                assert got == [DEVICE], (
                    f"recording {i}, {count('sample') - start} samples after the subscriber "
                    f"stopped: the estimator's state did not come within {REPLY_TIMEOUT_S:g} s"
                )
                i += 1
            print(f"{i} recordings, each with the estimator's state")
    finally:
        if reader is not None:
            reader.kill()
            reader.wait()
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
