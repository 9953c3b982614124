"""What a walk through the user documentation found: the claims corrected in the docs are what
the code and the libraries do."""

from __future__ import annotations

import re
from pathlib import Path

DOCS = Path(__file__).parents[1] / "docs"


def test_the_dashboard_connects_to_a_router_as_a_client_like_every_other_process():
    for doc in ("dashboard.md", "services.md", "wire.md"):
        for line in (DOCS / doc).read_text().splitlines():
            if re.match(r"\s*vdamp \w+ .*--connect tcp/192\.168\.1\.10:7447", line):
                assert "--mode client" in line, f"{doc}: {line}"
