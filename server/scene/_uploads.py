"""viser's own upload notification, taken down once the import has answered.

viser 1.1.1's upload button shows a notification of its own ("Uploading NAME (SIZE)" →
"File uploaded successfully.", closing after a few seconds), made in the browser with the
id ``"upload-" + transfer_uuid``. The server never learns that id through the public API:
the upload callback gets the file, not the transfer. So this listens to the client's
``FileTransferStartUpload`` message (which carries ``transfer_uuid``) and, when asked,
sends viser's ``RemoveNotificationMessage`` for that id. It goes out on the same
(broadcast) queue as the upload's last acknowledgement, so it arrives after it: the
browser has shown "uploaded successfully" and then hides it, leaving only the import's
own answer (a refusal, or "Imported"). A viser without these internals simply keeps its
notification.
"""

from __future__ import annotations

import contextlib
import threading

import viser

UPLOAD_NOTIFICATION_PREFIX = "upload-"
"""viser's client names its upload notification ``upload-<transfer uuid>``."""


class UploadNotices:
    """The newest upload's transfer id per tab, and taking its notification down."""

    def __init__(self, server: viser.ViserServer) -> None:
        self._server = server
        self._lock = threading.Lock()
        self._transfer_by_client: dict[int, str] = {}
        self.hidden = 0
        """viser upload notifications taken down."""
        with contextlib.suppress(Exception):  # internals of viser 1.1.1
            from viser import _messages

            self._remove_cls = _messages.RemoveNotificationMessage
            server._websock_server.register_handler(
                _messages.FileTransferStartUpload, self._on_start
            )

    def _on_start(self, client_id: int, message: object) -> None:
        with self._lock:
            self._transfer_by_client[client_id] = str(getattr(message, "transfer_uuid", ""))

    def hide(self, client_id: int | None) -> bool:
        """Take down tab ``client_id``'s newest upload notification; False if unknown."""
        with self._lock:
            tid = self._transfer_by_client.pop(client_id, None) if client_id is not None else None
        if not tid or not hasattr(self, "_remove_cls"):
            return False
        with contextlib.suppress(Exception):
            self._server._websock_server.queue_message(
                self._remove_cls(uuid=UPLOAD_NOTIFICATION_PREFIX + tid)
            )
            self.hidden += 1
            return True
        return False
