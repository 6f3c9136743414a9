"""A raw websocket client speaking viser's wire protocol, for tests and ``augur bench``.

Client to server, viser (1.1.1) sends one msgpack map per websocket message: the message's
fields plus ``"type"``, its class name. Nothing here goes through viser's own client, so
the server sees exactly what a hostile browser could send. Loopback only.
"""

from __future__ import annotations

import threading
from typing import Any

import msgspec
import viser
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect


def decode_window(payload: bytes) -> list[dict[str, Any]]:
    """Return the messages of one server-to-client websocket message (viser 1.1's wire).

    Layout: the msgpack part's size and its zstd-compressed size (8 bytes each, little
    endian), the compressed msgpack (a map whose ``"messages"`` are the message maps),
    then the raw binary arrays, which this leaves alone (placeholders stay in the maps).
    """
    import zstandard  # viser's own dependency, for the same format

    size = int.from_bytes(payload[:8], "little")
    compressed = int.from_bytes(payload[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(
        payload[16 : 16 + compressed], max_output_size=size
    )
    return list(msgspec.msgpack.decode(inner)["messages"])


class RawClient:
    """One websocket connection to a viser server, reading what it sends.

    Args:
        port: The server's port on 127.0.0.1.
        token: Put as ``?token=`` into the websocket URL.
        headers: Extra handshake headers (``Cookie``, ``Origin``...).
        keep: Decode what the server sends and keep it, in order, in ``messages``
            (else it is counted and dropped).
    """

    def __init__(
        self,
        port: int,
        token: str | None = None,
        headers: dict[str, str] | None = None,
        keep: bool = False,
    ) -> None:
        url = f"ws://127.0.0.1:{port}/" + ("" if token is None else f"?token={token}")
        self.ws: ClientConnection = connect(
            url,
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            additional_headers=headers,
            max_size=None,
            open_timeout=5.0,
        )
        self.received = 0
        self.keep = keep
        self.messages: list[dict[str, Any]] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        # viser counts a browser as connected (and runs its callbacks for it) from its
        # first camera message on, as the real client sends at once.
        self.send_camera()

    def _read(self) -> None:
        try:
            while True:
                payload = self.ws.recv()
                self.received += 1
                if self.keep and isinstance(payload, bytes):
                    self.messages.extend(decode_window(payload))
        except (ConnectionClosed, OSError):
            return

    def send_camera(self, image_height: int = 768, image_width: int = 1366) -> None:
        """Send a camera message as the browser does, its canvas ``image_width`` x
        ``image_height`` pixels (a resized window sends a new one)."""
        self.send(
            "ViewerCameraMessage",
            wxyz=(1.0, 0.0, 0.0, 0.0),
            position=(1.0, -1.0, 1.0),
            fov=0.7,
            near=0.01,
            far=100.0,
            image_height=image_height,
            image_width=image_width,
            look_at=(0.0, 0.0, 0.0),
            up_direction=(0.0, 0.0, 1.0),
        )

    def send(self, type_name: str, **fields: Any) -> None:
        self.ws.send(msgspec.msgpack.encode({"type": type_name, **fields}))

    def update(self, handle: Any, **updates: Any) -> None:
        """Send a ``GuiUpdateMessage`` naming ``handle`` (a viser handle or a uuid)."""
        uuid = handle if isinstance(handle, str) else handle._impl.uuid
        self.send("GuiUpdateMessage", uuid=uuid, updates=updates)

    def click(self, button: Any) -> None:
        self.update(button, value=True)

    def close(self) -> None:
        self.ws.close()
        self._reader.join(timeout=2.0)

    def __enter__(self) -> RawClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
