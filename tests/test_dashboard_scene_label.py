"""The 3D view's label and the readouts show the same sample, in every state the page is in.

The page applies a batch of GUI-only messages at once, and holds a batch that touches the 3D
scene until its next WebGL frame; sent in batches of their own, the readouts were drawn at once
and the label a frame later or more, from an older sample ("normal force 250 N" beside
"F_n 0 N"). The test takes the frames a real headless Chromium receives from an in-process
``vdamp demo`` (simulator, estimator, dashboard on one Zenoh session), and plays the label's and
the readouts' texts through them in order: after every frame the two agree.
"""

from __future__ import annotations

import re

import pytest
import zenoh

from tests.conftest import open_page, wait_until
from tests.test_dashboard_uploads import batches
from vdamp_dash.dashboard.app import Dashboard
from vdamp_dash.estimator_service import EstimatorService
from vdamp_dash.sim_service import SimService
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

pytestmark = pytest.mark.browser

LABEL = "/vpda/label"
FORCE_IN_LABEL = re.compile(r"normal force (\S+)")
DAMPING_IN_LABEL = re.compile(r"estimated damping (\S+)")
FORCE_IN_READOUTS = re.compile(r"F_n\W*(\S+)")
DAMPING_IN_READOUTS = re.compile(r"D̂\W*(\S+)")
#: label changes to see (about 3 a second, SLOW_HZ)
CHANGES = 8


def _texts(messages: list[dict], readouts: str) -> tuple[str | None, str | None]:
    """The label's text and the readouts' markdown set by ``messages`` (None: not set)."""
    label = md = None
    for m in messages:
        kind = m["type"]
        if kind == "LabelMessage" and m.get("name") == LABEL:
            label = m["props"]["text"]
        elif kind == "SceneNodeUpdateMessage" and m.get("name") == LABEL:
            label = m["updates"].get("text", label)
        elif m.get("uuid") == readouts:
            fields = m.get("props") if kind != "GuiUpdateMessage" else m["updates"]
            if fields and "_markdown" in fields:
                md = str(fields["_markdown"])
    return label, md


def test_the_label_and_the_readouts_change_in_the_same_batch(browser, tmp_path):
    endpoint = free_tcp_endpoint()
    frames: list[list[dict]] = []

    def on_frame(frame) -> None:
        if isinstance(frame, bytes):
            frames.append(batches(frame))

    with (
        zenoh.open(test_config(listen=endpoint)) as session,
        Dashboard(session, port=0, recordings=str(tmp_path)) as dash,
        EstimatorService(session),
        SimService(session, "rig1", reference={"profile": "eq31"}),
    ):
        readouts = dash.gui.readouts._impl.uuid
        page = open_page(
            browser, dash.url, on_websocket=lambda ws: ws.on("framereceived", on_frame)
        )
        try:

            def changes() -> int:
                texts = [_texts(f, readouts)[0] for f in list(frames)]
                return len({t for t in texts if t and FORCE_IN_LABEL.search(t)})

            # (Playwright hands the page's frames over while the test is inside one of its calls)
            wait_until(
                lambda: page.wait_for_timeout(100) or changes() >= CHANGES,
                120,
                what=f"{CHANGES} label texts",
            )
        finally:
            page.close()

    label = md = None
    compared, forces = 0, set()
    for i, frame in enumerate(frames):
        new_label, new_md = _texts(frame, readouts)
        label = new_label if new_label is not None else label
        md = new_md if new_md is not None else md
        if label is None or md is None or not FORCE_IN_LABEL.search(label):
            continue
        force = FORCE_IN_LABEL.search(label).group(1)
        damping = DAMPING_IN_LABEL.search(label).group(1)
        assert FORCE_IN_READOUTS.search(md).group(1) == force, (i, label, md)
        # the readouts give D̂ to 3 decimals, the label to 2
        shown = DAMPING_IN_READOUTS.search(md).group(1)
        if damping != "–":
            assert abs(float(shown) - float(damping)) <= 0.005 + 1e-9, (i, label, md)
        compared += 1
        forces.add(force)
    assert compared >= CHANGES and len(forces) >= 3, (compared, forces)
