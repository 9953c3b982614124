"""``vdamp record --repair`` names the file it could not write, not the one it read."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

from tests.test_record_fixtures import session_messages, write_session

ROOT = Path(__file__).parents[1]


def _small_files(limit: int):
    """In the child: files may grow to ``limit`` bytes only (a real EFBIG on write, as on a full
    disk: the write's OSError names no file)."""

    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    return apply


def test_a_copy_that_cannot_be_written_is_named_and_the_input_kept(tmp_path):
    killed = tmp_path / "killed.mcap"
    write_session(killed, session_messages(duration=3.0, record_from=0.5), finish=False)
    before = killed.read_bytes()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run(
        [sys.executable, "-m", "vdamp_dash.cli", "record", "--repair", str(killed), "--quiet"],
        preexec_fn=_small_files(len(before) // 2),
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=120,
    )
    assert p.returncode == 2, p.stderr
    last = p.stderr.strip().splitlines()[-1]
    out = tmp_path / "killed.repaired.mcap"
    assert last.startswith(f"vdamp: error: {out}: File too large"), last
    assert f"no copy written ({killed} is unchanged)" in last, last
    assert "Traceback" not in p.stderr
    assert killed.read_bytes() == before
    assert sorted(f.name for f in tmp_path.iterdir()) == ["killed.mcap"]  # no part left


def test_the_default_copy_is_named_next_to_the_input(tmp_path):
    from vdamp_dash import mcap_io

    assert mcap_io.repair_output("a/b.mcap") == "a/b.repaired.mcap"
    assert mcap_io.repair_output("a/b.MCAP") == "a/b.repaired.mcap"
    assert mcap_io.repair_output("a/b", "c.mcap") == "c.mcap"
