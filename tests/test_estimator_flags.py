"""The estimator flags (``vdamp_dash.estimator_flags``): one per EstimatorParams field, each
with a help that says what the parameter is and its unit, taken from the dataclass's docstring."""

from __future__ import annotations

import argparse
import re
from dataclasses import fields

import pytest

from estimator import EstimatorParams
from vdamp_dash import cli
from vdamp_dash.estimator_flags import add_estimator_arguments, field_help

#: the unit (or "dimensionless") each field's help must name
UNITS = {
    "lambda_min": "dimensionless",
    "lambda_c": "dimensionless",
    "rho": "dimensionless",
    "w0": "N·m·s/rad",
    "sigma0": "N²·m²",
    "v_hold": "rad/s",
    "outlier": "RMS",
    "v_max": "rad/s",
    "tau_max": "N·m",
}


def _helps(parser: argparse.ArgumentParser) -> dict[str, str]:
    return {a.dest: a.help for a in parser._actions if a.option_strings}


def test_every_field_has_a_help_from_its_docstring_entry():
    helps = field_help()
    assert set(helps) == {f.name for f in fields(EstimatorParams)}
    for name, text in helps.items():
        # a meaning in words, not a bare number, a default or a type
        assert len(re.findall(r"[A-Za-z]{3,}", text)) >= 4, (name, text)
        assert "default" not in text.lower(), (name, text)
        assert "``" not in text, (name, text)
        assert name not in UNITS or UNITS[name] in text, (name, text)


def test_the_help_is_the_first_sentence_of_the_field_entry():
    """Derived from the docstring, so that the docs and the flags say the same thing."""
    doc = " ".join(EstimatorParams.__doc__.replace("``", "").split())
    for name, text in field_help().items():
        assert f"{name} : " in doc
        entry = doc.split(f"{name} : ", 1)[1]
        assert " ".join(text.split()) in entry.split(" : ", 1)[0], (name, text)


@pytest.mark.parametrize("command", ["estimate", "estimator", "replay", "report"])
def test_each_commands_estimator_flag_gives_meaning_unit_and_default(command):
    parser = cli.build_parser([command])
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = _helps(sub.choices[command])
    meanings = field_help()
    defaults = EstimatorParams()
    for f in fields(EstimatorParams):
        text = helps[f.name]
        assert text.endswith(f"(default {getattr(defaults, f.name)})"), (f.name, text)
        meaning = text.rsplit(" (default", 1)[0]
        assert meaning.lower() == meanings[f.name].lower(), (f.name, text)


def test_help_renders(capsys):
    """argparse formats every help (a '%' in a docstring would break it)."""
    parser = argparse.ArgumentParser(prog="x")
    add_estimator_arguments(parser)
    parser.print_help()
    out = " ".join(capsys.readouterr().out.split())
    assert "--v-hold X dead-zone speed in rad/s" in out
    assert "--rho X sensitivity of the variable forgetting factor" in out
