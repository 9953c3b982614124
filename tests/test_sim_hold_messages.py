"""The error for holds that do not fit their period names the flags on the command line and the
fields in Python, with the numbers."""

from __future__ import annotations

import pytest

from sim import Excitation
from vdamp_dash.cli import main


def test_cli_names_the_flags(capsys):
    assert main(["sim", "--hold", "20", "--hold-every", "10", "--no-multicast"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: --hold-every: must exceed --hold + 2 * --blend ("), err
    assert "20 + 2 * 0.5 = 21 s), got 10" in err
    assert "hold_duration" not in err and "hold_every" not in err and " blend" not in err


def test_api_names_the_fields():
    with pytest.raises(ValueError) as info:
        Excitation(hold_duration=2.0, hold_every=3.0, blend=0.6)
    msg = str(info.value)
    assert msg.startswith("hold_every: must exceed hold_duration + 2 * blend ("), msg
    assert "2 + 2 * 0.6 = 3.2 s), got 3" in msg
