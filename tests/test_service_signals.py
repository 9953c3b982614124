"""``vdamp_dash.service``'s signal helpers, in this process's main thread."""

from __future__ import annotations

import signal
import time

import pytest

from vdamp_dash.service import deferred_sigint


def test_a_ctrl_c_in_code_that_catches_everything_is_delivered_after_it():
    """trimesh's import catches every exception around its optional imports, a Ctrl-C's
    KeyboardInterrupt included: in deferred_sigint() the Ctrl-C waits for the block's end.

    The test sets Python's own Ctrl-C handler first: a suite started in the background
    (``bash scripts/test.sh > log &``) inherits SIGINT ignored, and deferred_sigint() rightly
    leaves an ignored SIGINT ignored (the next test)."""
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        swallowed = False
        with pytest.raises(KeyboardInterrupt):
            with deferred_sigint():
                try:
                    signal.raise_signal(signal.SIGINT)
                    time.sleep(0.01)
                except BaseException:  # what trimesh does
                    swallowed = True
        assert not swallowed
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGINT, outer)


def test_deferred_sigint_leaves_an_ignored_sigint_ignored():
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with deferred_sigint():
            signal.raise_signal(signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)
