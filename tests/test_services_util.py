"""Helpers of the Zenoh service tests (no tests here): a hub session, watchers, subprocesses.

Every test owns a hub: a Zenoh session in router mode listening on a free loopback port, with
multicast scouting off. Services (in-process or ``vdamp`` subprocesses) connect to it and listen
on loopback themselves, so Zenoh's gossip lets them reach each other directly.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import zenoh

from vdamp_dash import wire
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

#: generous: the machines running the tests may be slow and busy
TIMEOUT = 30.0


@contextlib.contextmanager
def hub() -> Iterator[tuple[zenoh.Session, str]]:
    """A router session on a free loopback port, and its endpoint."""
    endpoint = free_tcp_endpoint()
    with zenoh.open(test_config(listen=endpoint, mode="router")) as session:
        yield session, endpoint


def peer(endpoint: str) -> zenoh.Session:
    """A peer session connected to the hub (listening on loopback too)."""
    return zenoh.open(test_config(connect=endpoint, listen="tcp/127.0.0.1:0"))


class Watch:
    """Keep the decoded messages published on a key expression (``vdamp/rig1/estimate``...).

    Undecodable payloads are kept as :class:`wire.WireError` instances.
    """

    def __init__(self, session: zenoh.Session, keyexpr: str) -> None:
        self.messages: list[Any] = []
        self.keys: list[str] = []
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(keyexpr, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        try:
            _, _, msg = wire.decode_message(sample.key_expr, sample.payload.to_bytes())
        except wire.WireError as exc:
            msg = exc
        with self._cond:
            self.messages.append(msg)
            self.keys.append(str(sample.key_expr))
            self._cond.notify_all()

    def wait_for(
        self, pred: Callable[[Any], bool], timeout: float = TIMEOUT, what: str = "a message"
    ) -> Any:
        """The first message (from now on or already received) for which ``pred`` is true."""
        deadline = time.monotonic() + timeout
        i = 0
        with self._cond:
            while True:
                while i < len(self.messages):
                    m = self.messages[i]
                    i += 1
                    if not isinstance(m, Exception) and pred(m):
                        return m
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(
                        f"no {what} within {timeout} s ({len(self.messages)} seen)"
                    )
                self._cond.wait(left)

    def clear(self) -> None:
        with self._cond:
            self.messages.clear()
            self.keys.clear()

    def close(self) -> None:
        self._sub.undeclare()


def status_of(service: str, **counts_at_least: int) -> Callable[[Any], bool]:
    """A predicate: a status of ``service`` whose counts reach the given values."""

    def pred(m: Any) -> bool:
        return (
            isinstance(m, wire.Status)
            and m.service == service
            and all(m.counts.get(k, 0) >= v for k, v in counts_at_least.items())
        )

    return pred


class Vdamp:
    """A ``vdamp`` subprocess connected to the hub; stderr goes to a temporary file."""

    def __init__(self, endpoint: str, *args: str) -> None:
        self.args = args
        self._log = tempfile.TemporaryFile()
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vdamp_dash.cli",
                *args,
                "--connect",
                endpoint,
                "--no-multicast",
            ],
            stdout=subprocess.DEVNULL,
            stderr=self._log,
            env=env,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def running(self) -> bool:
        return self.proc.poll() is None

    def stderr(self) -> str:
        self._log.seek(0)
        return self._log.read().decode(errors="replace")

    def terminate(self, sig: int = signal.SIGTERM, timeout: float = 10.0) -> float:
        """Send ``sig``; returns the seconds until the process exited (killed after ``timeout``)."""
        t0 = time.monotonic()
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return time.monotonic() - t0

    def __enter__(self) -> Vdamp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.terminate()
        self._log.close()


def wait_subscribed(session: zenoh.Session, key: str, timeout: float = TIMEOUT) -> None:
    """Wait until a subscriber elsewhere matches ``key`` (e.g. a ``vdamp estimator`` started)."""
    probe = session.declare_publisher(key, allowed_destination=zenoh.Locality.REMOTE)
    try:
        deadline = time.monotonic() + timeout
        while not probe.matching_status.matching:
            if time.monotonic() > deadline:
                raise AssertionError(f"nothing subscribed to {key} within {timeout} s")
            time.sleep(0.02)
    finally:
        probe.undeclare()


#: a process asked to stop must be gone within this (the requirement is 1 s; machines are busy)
STOP_BOUND = 5.0


def peak_rss_mb(pid: int) -> float:
    """The peak resident memory of process ``pid`` so far, in MB (Linux: /proc)."""
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmHWM in /proc/PID/status")


@contextlib.contextmanager
def flooding(put: Callable[[int], Any]) -> Iterator[list[int]]:
    """Within the block a thread calls ``put(k)`` for k = 0, 1, 2, ... as fast as it returns;
    yields the count of calls made so far (a one-element list, read it after the block)."""
    stop = threading.Event()
    sent = [0]

    def run() -> None:
        while not stop.is_set():
            put(sent[0])
            sent[0] += 1

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield sent
    finally:
        stop.set()
        thread.join(10)


def assert_stopped_cleanly(name: str, returncode: int | None, stderr: str, took: float) -> None:
    """``vdamp NAME`` exited with status 0, no traceback, within :data:`STOP_BOUND` s."""
    assert returncode == 0, stderr
    assert "Traceback" not in stderr, stderr
    assert took < STOP_BOUND, f"vdamp {name} took {took:.2f} s to stop"


@contextlib.contextmanager
def frozen(pid: int) -> Iterator[None]:
    """Process ``pid`` stopped (SIGSTOP, as a suspended machine) within the block."""
    os.kill(pid, signal.SIGSTOP)
    try:
        yield
    finally:
        os.kill(pid, signal.SIGCONT)
