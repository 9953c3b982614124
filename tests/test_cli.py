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


# --------------------------------------------------------------------------------------------
# every subcommand's help: it works, and its summary has one source
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_command_help_works_and_starts_with_its_modules_help(capsys, name):
    import importlib

    out = _help(capsys, name)
    assert out.startswith(f"usage: vdamp {name}"), out
    mod = importlib.import_module(COMMANDS[name])
    assert " ".join(mod.HELP.split()) in " ".join(out.split()), (mod.HELP, out)


@pytest.mark.parametrize("name", list(BENCHES))
def test_every_bench_help_works(capsys, name):
    out = _help(capsys, "bench", name)
    assert out.startswith(f"usage: vdamp bench {name}"), out
    assert " ".join(BENCHES[name][1].split()) in " ".join(out.split()), out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_the_top_help_shows_the_modules_own_help(name):
    """``vdamp --help`` reads each summary from the module's source: the same text as its
    ``HELP`` once imported (no second copy to drift)."""
    import importlib

    from vdamp_dash.cli import summary

    assert summary(name) == importlib.import_module(COMMANDS[name]).HELP


def test_top_help_imports_no_command_module():
    """``vdamp --help`` stays fast: it imports none of the commands' modules (nor viser,
    Zenoh, numpy or matplotlib), only reads their sources; ``bench``'s list is cheap."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from vdamp_dash.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print('MODULES', *sorted(sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    loaded = set(r.stdout.rsplit("MODULES", 1)[1].split())
    slow = {"viser", "zenoh", "numpy", "matplotlib", "estimator", "sim"}
    assert loaded & slow == set()
    commands = {m for n, m in COMMANDS.items() if n != "bench"}
    assert loaded & commands == set()
    assert "estimate" in r.stdout and "benchmarks:" in r.stdout


def _flag_helps(parser) -> dict[str, str]:
    import argparse

    out: dict[str, str] = {}
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for name, p in a.choices.items():
                out.update({f"{name} {k}": v for k, v in _flag_helps(p).items()})
        elif a.dest != "help" and a.help != argparse.SUPPRESS:
            out["/".join(a.option_strings) or a.dest] = a.help or ""
    return out


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_flag_says_more_than_its_default(name):
    """Each argument's help has words besides its default (``default 1000.0`` alone, as the
    estimator flags had, says nothing of what the flag is)."""
    import argparse

    from vdamp_dash.cli import build_parser

    parser = build_parser([name])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = _flag_helps(sub.choices[name])
    assert helps
    for flag, text in helps.items():
        words = re.sub(r"\(?\bdefault\b:?\s*[^);]*\)?", "", text)
        assert len(re.findall(r"[A-Za-z]{2,}", words)) >= 2, (name, flag, text)


def test_bench_paper_help_shows_its_defaults(capsys):
    out = " ".join(_help(capsys, "bench", "paper").split())
    for flag, default in (("--duration", "120.0"), ("--seed", "1"), ("--out", "out/bench-paper")):
        part = out.split(f"{flag} {flag[2:].upper()}", 2)[-1]
        assert part.split(" --", 1)[0].rstrip(")").endswith(f"(default {default}"), (flag, part)
