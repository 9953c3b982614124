"""Uploads refused as soon as a tab announces them, and no upload kept in memory.

How viser's upload button works (viser 1.1, ``client/src/components/UploadButton.tsx`` and
``GuiApi._handle_file_transfer_start`` / ``_handle_file_transfer_part``): the tab sends
``FileTransferStartUpload`` (file name, MIME type, ``size_bytes``, ``part_count``) and then every
512 KiB part, without waiting for the server; the server keeps the parts in memory, joins them,
stores the file as the button's ``value`` (for good) and calls ``on_upload``. The tab shows its
own notification, "Uploading NAME (SIZE)" with a progress bar, which becomes "File uploaded
successfully." when the server acknowledges every byte; only that acknowledgement ends the
upload on the tab (until then the button stays disabled).

There is no message that tells a tab to stop sending, so a refused file still crosses the
network (the browser reads and sends all of it). But the server knows the size from the first
message: :class:`UploadGuard` takes viser's handler of that message, and an upload that is empty
or over the limit is not handed on. viser then keeps none of its parts (a part of a transfer it
does not know is dropped as it arrives), and ``on_upload`` never runs. The tab is answered in
one batch: the acknowledgement of the whole size (its upload ends, the button is enabled again),
the removal of its "Uploading" notification (so its "File uploaded successfully." is not
shown: the tab's later update of a removed notification does nothing) and the refusal. An empty
file is the exception: the tab takes 0 of 0 bytes as done as soon as it starts, and says "File
uploaded successfully." before it has sent anything; the refusal removes it.

An upload that passes is handed to viser as before; :func:`take_upload` takes the file out of
the button (viser would keep it referenced until the next upload) and, once the dashboard has
said how it went, :meth:`UploadGuard.done` removes the tab's "Uploading" notification, so the
tab is left with one notification: the dashboard's.

This uses viser's server-side internals (the websocket server's handler list, the upload
handler, a client's message queue): :attr:`UploadGuard.installed` says whether it could (a viser
without them gets the checks after the transfer only, as before).
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable
from typing import Any

import viser
from viser import UploadedFile

log = logging.getLogger("vdamp.dash")


def notification_id(transfer_uuid: str) -> str:
    """The id of the tab's own "Uploading" notification of a transfer (UploadButton.tsx)."""
    return "upload-" + transfer_uuid


def take_upload(button: viser.GuiUploadButtonHandle) -> UploadedFile:
    """The file just uploaded with ``button``; the button no longer holds it (viser keeps the
    last upload as the button's value, a refused one as well)."""
    up = button.value
    button._impl.value = UploadedFile("", b"")  # (the setter would send it to the tabs)
    return up


class UploadGuard:
    """Refuse ``button``'s uploads that ``check(name, size)`` refuses, before their data come.

    Parameters
    ----------
    server : viser.ViserServer
    button : viser.GuiUploadButtonHandle
    check : callable
        ``check(file_name, size_bytes)`` raises ValueError with the reason to refuse.
    title : str
        The refusal notification's title.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        button: viser.GuiUploadButtonHandle,
        check: Callable[[str, int], None],
        title: str = "Upload refused",
    ) -> None:
        self.server, self.button, self.check, self.title = server, button, check, title
        #: the last uploads refused at their start: (file name, reason), oldest first
        self.refused: deque[tuple[str, str]] = deque(maxlen=20)
        self._lock = threading.Lock()
        self._transfers: dict[tuple[Any, str], list[str]] = {}  # (client, name) -> uuids
        self.installed = False
        try:
            from viser._messages import (
                FileTransferPartAck,
                FileTransferStartUpload,
                RemoveNotificationMessage,
            )

            self._ack, self._remove = FileTransferPartAck, RemoveNotificationMessage
            self._ws = server._websock_server
            self._viser_start = server.gui._handle_file_transfer_start
            self._ws.unregister_handler(FileTransferStartUpload, self._viser_start)
            self._ws.register_handler(FileTransferStartUpload, self._on_start)
            self.installed = True
        except (ImportError, AttributeError, AssertionError, ValueError) as exc:
            log.warning("uploads are checked only once received (viser changed? %s)", exc)

    def _on_start(self, client_id: Any, message: Any) -> None:
        if message.source_component_uuid != self.button._impl.uuid:
            self._viser_start(client_id, message)
            return
        try:
            self.check(message.filename, int(message.size_bytes))
        except ValueError as exc:
            self._refuse(client_id, message, str(exc))
            return
        with self._lock:
            key = (client_id, message.filename)
            self._transfers.setdefault(key, []).append(message.transfer_uuid)
        self._viser_start(client_id, message)

    def _refuse(self, client_id: Any, message: Any, reason: str) -> None:
        log.warning("%s: %s", self.title, reason)
        self.refused.append((message.filename, reason))
        client = self.server.get_clients().get(client_id)
        if client is None:  # the tab has gone
            return
        size = max(0, int(message.size_bytes))
        conn = client._websock_connection
        with client.atomic():  # one batch: the tab never draws "File uploaded successfully."
            conn.queue_message(
                self._ack(
                    source_component_uuid=message.source_component_uuid,
                    transfer_uuid=message.transfer_uuid,
                    transferred_bytes=size,
                    total_bytes=size,
                )
            )
            conn.queue_message(self._remove(notification_id(message.transfer_uuid)))
            client.add_notification(self.title, reason, color="red", auto_close_seconds=8.0)

    def done(self, event: viser.GuiEvent, name: str) -> None:
        """The dashboard has told the tab of ``event`` how its upload of ``name`` went: remove
        the tab's own notification of that upload (its "File uploaded successfully.")."""
        key = (event.client_id, name)
        with self._lock:
            uuids = self._transfers.get(key, [])
            uuid = uuids.pop(0) if uuids else None
            if not uuids:
                self._transfers.pop(key, None)
        conn = getattr(event.client, "_websock_connection", None)
        if uuid is not None and conn is not None:
            conn.queue_message(self._remove(notification_id(uuid)))
