"""Uploads from a real headless Chromium to an in-process dashboard: what the tab shows.

viser's upload button shows its own notification, "Uploading NAME" and then "File uploaded
successfully."; the dashboard's refusal (an empty file, one over the limit) must be all the tab
is left with, and the button must be usable again.
"""

from __future__ import annotations

import pytest
import zenoh

from tests.conftest import open_page, wait_until
from vdamp_dash.dashboard.app import Dashboard
from vdamp_dash.zenoh_conf import free_tcp_endpoint, test_config

pytestmark = pytest.mark.browser

VISER_DONE = "File uploaded successfully."

#: every notification text the page has shown, kept by a MutationObserver
WATCH = """() => {
  window.__seen = [];
  const note = () => document.querySelectorAll('.mantine-Notification-root')
    .forEach(n => { if (!window.__seen.includes(n.textContent)) window.__seen.push(n.textContent); });
  new MutationObserver(note).observe(document.body,
    {childList: true, subtree: true, characterData: true});
}"""


def batches(frame: bytes) -> list[dict]:
    """The messages of one of viser's websocket frames (zstd-compressed msgpack, then the
    binary buffers: ``infra._infra._message_producer``)."""
    import msgspec
    import zstandard

    size, packed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + packed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]


def test_a_refused_upload_leaves_only_the_refusal_on_the_tab(browser, tmp_path):
    with zenoh.open(test_config(listen=free_tcp_endpoint())) as session:
        dash = Dashboard(session, port=0, recordings=str(tmp_path)).start()
        frames: list[list[dict]] = []  # the messages the tab received, frame by frame

        def on_frame(frame) -> None:
            if isinstance(frame, bytes):
                frames.append(batches(frame))

        page = open_page(
            browser, dash.url, on_websocket=lambda ws: ws.on("framereceived", on_frame)
        )
        try:
            rec = dash.recording
            rec.max_upload_bytes = 1 << 20  # 1 MiB, so that an oversized file is quick to make
            page.get_by_text("Recording and replay").first.click(force=True)
            button = page.get_by_role("button", name="Upload .mcap")
            button.wait_for(state="visible")
            page.evaluate(WATCH)
            upload = page.locator("input[type=file]").first

            def seen() -> list[str]:
                return page.evaluate("() => window.__seen")

            def refused(name: str, data: bytes, reason: str) -> None:
                page.evaluate("() => { window.__seen = []; }")
                upload.set_input_files(
                    files=[{"name": name, "mimeType": "application/octet-stream", "buffer": data}]
                )
                wait_until(
                    lambda: any("Upload refused" in t and reason in t for t in seen()),
                    60,
                    what=f"the refusal of {name}",
                )
                wait_until(button.is_enabled, 30, what="the upload button enabled again")
                wait_until(
                    lambda: page.get_by_text(f"Uploading {name}").count() == 0,
                    30,
                    what=f"the tab's own notification of {name} to go",
                )

            # over the limit: the tab never shows "File uploaded successfully."
            refused("big.mcap", b"\x89MCAP0\r\n" + bytes(3 << 20), "more than the limit of 1 MiB")
            page.wait_for_timeout(500)  # (a late "File uploaded successfully." would show now)
            assert not [t for t in seen() if VISER_DONE in t], seen()
            # empty: viser's client calls an empty file done before it sends anything (its
            # UploadButton.tsx takes 0 of 0 bytes as complete), so its "File uploaded
            # successfully." is drawn at once; the dashboard removes it with its refusal
            refused("empty.mcap", b"", "the file is empty")
            assert page.get_by_text(VISER_DONE).count() == 0
            assert [name for name, _ in rec.upload_guard.refused] == ["big.mcap", "empty.mcap"]
            assert dash.server.gui._current_file_upload_states == {}
            assert list(tmp_path.iterdir()) == []
            # a tab's notification is removed in the batch that brings the refusal
            for name in ("big.mcap", "empty.mcap"):
                [batch] = [b for b in frames if any(name in str(m.get("props", "")) for m in b)]
                kinds = [m["type"] for m in batch]
                assert "FileTransferPartAck" in kinds and "NotificationShowMessage" in kinds
                assert any(
                    m["type"] == "RemoveNotificationMessage" and m["uuid"].startswith("upload-")
                    for m in batch
                )
            # refused once received (not MCAP): the tab is left with the dashboard's refusal only
            upload.set_input_files(
                files=[{"name": "notes.mcap", "mimeType": "text/plain", "buffer": b"hello"}]
            )
            page.get_by_text("not an MCAP file").first.wait_for(timeout=60_000)
            wait_until(
                lambda: page.get_by_text(VISER_DONE).count() == 0,
                30,
                what="viser's own notification of the upload to go",
            )
        finally:
            page.close()
            dash.close()
