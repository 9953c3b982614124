"""``vdamp record``'s command line: flags that ``--repair`` does not use."""

from __future__ import annotations

import pytest

from tests.test_record_fixtures import session_messages, write_session
from vdamp_dash import cli


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--device", "rig1", "--duration", "5"], "--duration, --device: not used by --repair"),
        (["--folder", "x"], "--folder: not used by --repair"),
        (["--state-timeout", "2"], "--state-timeout: not used by --repair"),
        (["--connect", "tcp/127.0.0.1:7447", "--no-multicast"], "--connect, --no-multicast:"),
    ],
)
def test_repair_refuses_flags_it_does_not_use(tmp_path, capsys, flags, named):
    path = tmp_path / "s.mcap"
    write_session(path, session_messages(duration=1.5, record_from=0.5))
    out = tmp_path / "fixed.mcap"
    assert cli.main(["record", "--repair", str(path), "-o", str(out), *flags]) == 2
    err = capsys.readouterr().err
    assert err.startswith("vdamp: error: ") and named in err, err
    assert "it takes -o OUT and --quiet" in err and not out.exists()
    assert cli.main(["record", "--repair", str(path), "-o", str(out), "--quiet"]) == 0
