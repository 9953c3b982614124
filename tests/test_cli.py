"""The ``vdamp`` command itself: its help lists every subcommand as it is."""

from __future__ import annotations

import re

import pytest

from vdamp_dash.bench.cli import BENCHES
from vdamp_dash.cli import COMMANDS, main


def _help(capsys, *argv: str) -> str:
    with pytest.raises(SystemExit) as info:
        main([*argv, "--help"])
    assert info.value.code == 0
    return capsys.readouterr().out


def test_top_help_lists_every_command_and_every_bench(capsys):
    out = _help(capsys)
    for name in COMMANDS:
        assert re.search(rf"^\s+{re.escape(name)}\s", out, re.M), (name, out)
    line = next(x for x in out.splitlines() if x.split()[:1] == ["bench"])
    assert re.findall(r"\w+", line.split("benchmarks:", 1)[1]) == list(BENCHES), line


def test_bench_help_lists_every_bench(capsys):
    out = _help(capsys, "bench")
    summary = next(x for x in out.splitlines() if x.startswith("benchmarks:"))
    assert re.findall(r"\w+", summary.split(":", 1)[1]) == list(BENCHES), summary
    for name in BENCHES:
        assert re.search(rf"^\s+{name}\s", out, re.M), (name, out)


def _takes_zenoh_flags(capsys, name: str) -> bool:
    return "--zenoh-config" in _help(capsys, name)


def test_readme_names_the_commands_that_take_the_zenoh_flags(capsys):
    """The README's sentence on the Zenoh flags names exactly the commands that take them."""
    from pathlib import Path

    text = (Path(__file__).parents[1] / "README.md").read_text()
    sentence = text[text.index("The commands that join the Zenoh network") :]
    sentence = sentence[: sentence.index("take the Zenoh flags")]
    named = re.findall(r"`([a-z-]+)`", sentence)
    assert named, sentence
    with_flags = [name for name in COMMANDS if _takes_zenoh_flags(capsys, name)]
    assert named == with_flags
