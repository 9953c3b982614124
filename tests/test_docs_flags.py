"""docs/dashboard.md names every flag of ``vdamp demo`` and ``vdamp dash``, and no flag they do not
have."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from vdamp_dash import demo
from vdamp_dash.dashboard import app

DOC = Path(__file__).parents[1] / "docs" / "dashboard.md"


def _flags(module) -> set[str]:
    parser = argparse.ArgumentParser()
    module.add_arguments(parser)
    return {s for a in parser._actions for s in a.option_strings if s.startswith("--")} - {"--help"}


def test_dashboard_doc_names_every_flag_of_demo_and_dash():
    running = DOC.read_text().split("## Running it", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"`(--[a-z][a-z0-9-]*)", running))
    flags = _flags(demo) | _flags(app)
    assert flags - named == set(), "not in docs/dashboard.md"
    assert named - flags == set(), "in docs/dashboard.md but no flag of demo or dash"
