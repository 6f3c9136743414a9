"""Every message a browser sends is input to check, not a command: the one gate.

viser (1.1.1) applies what a client sends with little checking: ``GuiApi._handle_gui_updates``
sets *any* attribute the client names on a control's state (``update_cb``, ``removed``,
``props``...), also of disabled or hidden controls, and casts ``value`` without bounds. One
message could empty STOP's callback list for every browser. So this module puts one gate
in front of viser's dispatch, at the one place viser hands a received message to its
handlers, ``WebsockServer._handle_incoming_message(client_id, message)`` (the server-wide
handlers) and the same method of each client's connection (the per-browser ones). The gate
replaces that bound method on the instance; nothing else of viser is changed.

What passes:

- ``GuiUpdateMessage``: only ``{"value": v}`` for a control that exists, is enabled and
  visible (its folders too), with ``v`` of the control's type and inside its bounds
  (slider and number min/max, dropdown options, vector bounds, text length); a button
  press is ``{"value": True}``. A read-only viewer (see :mod:`app.dashboard.access`) may
  press only the stop buttons.
- file uploads: started on an enabled, visible upload button by an editor, at most
  ``max_upload_bytes`` declared, one at a time per browser, and no part beyond the size
  declared (viser buffers parts in memory until the upload completes).
- the camera, render replies and local-storage replies a browser sends about itself.

Everything else (forms, command palette, button holds, scene pointer events, share-URL
requests, unknown types) is dropped. Each drop is logged once per browser (first drop with
its reason, then a count when the browser leaves), never raised: a hostile browser learns
nothing and slows nothing.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import viser
import viser._messages as vm
from viser import infra

_LOG = logging.getLogger(__name__)

VISER_VERSION = "1.1.1"
"""The viser version whose dispatch this gate was written against (tests pin it)."""
MAX_TEXT_CHARS = 1000
"""Longest text a browser may put in a text box."""
MAX_UPLOAD_BYTES = 20 * 1024 * 1024
"""Largest upload accepted (20 MiB: tracker files and recordings are far smaller)."""
UPLOAD_PART_BYTES = 512 * 1024
"""The part size of viser's browser client (``UploadButton.tsx``)."""

Role = str
"""``"editor"`` (may change controls), ``"viewer"`` (sees everything, presses only stop)."""
EDITOR: Role = "editor"
VIEWER: Role = "viewer"

_ALWAYS_ALLOWED = (
    vm.ViewerCameraMessage,  # each browser's own camera
    vm.GetRenderResponseMessage,  # the render a report asked that browser for
    vm.LocalStorageGetItemResponseMessage,
)

Dispatch = Callable[[infra.ClientId, infra.Message], Coroutine[Any, Any, None]]


@dataclass
class _Upload:
    client_id: int
    declared: int
    received: int = 0


@dataclass
class _ClientLog:
    first_logged: bool = False
    dropped: int = 0
    reasons: set[str] = field(default_factory=set)


class MessageGuard:
    """The gate in front of one viser server's message dispatch.

    Args:
        server: The viser server; the gate is installed at once.
        role_of: Returns the role of a connected client id (access control decides);
            default: everyone is an editor.
        max_upload_bytes: Largest upload accepted.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        role_of: Callable[[int], Role] | None = None,
        max_upload_bytes: int = MAX_UPLOAD_BYTES,
    ) -> None:
        self.server = server
        self.gui = server.gui
        self.role_of = role_of or (lambda _client_id: EDITOR)
        self.max_upload_bytes = max_upload_bytes
        self._stop_uuids: set[str] = set()
        self._uploads: dict[str, _Upload] = {}
        self._logs: dict[int, _ClientLog] = {}
        self._lock = threading.Lock()
        websock = server._websock_server
        websock._handle_incoming_message = self._gate(  # type: ignore[method-assign,assignment]
            websock._handle_incoming_message, server_wide=True
        )
        websock.on_client_connect(self._guard_connection)
        websock.on_client_disconnect(self._forget)

    # --- configuration --------------------------------------------------------------------

    def allow_stop(self, button: viser.GuiButtonHandle) -> None:
        """Let read-only viewers press ``button`` too (a stop must work for everyone)."""
        self._stop_uuids.add(button._impl.uuid)

    # --- the gate -------------------------------------------------------------------------

    def _gate(self, dispatch: Dispatch, server_wide: bool) -> Dispatch:
        async def gated(client_id: infra.ClientId, message: infra.Message) -> None:
            reason = self.check(client_id, message) if server_wide else None
            if not server_wide and not isinstance(message, _ALWAYS_ALLOWED):
                # A browser's own connection only takes the replies it owns, and the
                # values of its own controls (``client.gui``: they change its view only);
                # every other GUI message was judged (and logged) by the server-wide gate.
                if self.check_own_update(client_id, message) is None:
                    await dispatch(client_id, message)
                return
            if reason is not None:
                self._log_drop(client_id, message, reason)
                return
            await dispatch(client_id, message)

        return gated

    def _guard_connection(self, connection: infra.WebsockClientConnection) -> None:
        connection._handle_incoming_message = self._gate(  # type: ignore[method-assign,assignment]
            connection._handle_incoming_message, server_wide=False
        )

    def check(self, client_id: int, message: infra.Message) -> str | None:
        """Return why ``message`` from ``client_id`` is dropped, None when it may pass."""
        if isinstance(message, _ALWAYS_ALLOWED):
            return None
        if isinstance(message, vm.GuiUpdateMessage):
            return self._check_update(client_id, message)
        if isinstance(message, vm.FileTransferStartUpload):
            return self._check_upload_start(client_id, message)
        if isinstance(message, vm.FileTransferPart):
            return self._check_upload_part(client_id, message)
        return f"message type {type(message).__name__} is not accepted from browsers"

    def _own_handle(self, client_id: int, uuid: str) -> Any:
        """Return the control ``uuid`` of browser ``client_id``'s own GUI, or None."""
        client = self.server.get_clients().get(client_id)
        return None if client is None else client.gui._gui_input_handle_from_uuid.get(uuid)

    def check_own_update(self, client_id: int, message: infra.Message) -> str | None:
        """Return why a browser's own-connection message is dropped, None when it may pass.

        Only ``{"value": v}`` for an enabled, visible control of that browser's own GUI,
        with ``v`` valid for it; viewers too (it changes nothing but their own view).
        """
        if not isinstance(message, vm.GuiUpdateMessage):
            return "not a control update"
        handle = self._own_handle(client_id, message.uuid)
        if handle is None or handle._impl.removed:
            return f"no control {message.uuid!r} of this browser"
        props = handle._impl.props
        if set(message.updates) != {"value"}:
            return "only 'value' may be set"
        if getattr(props, "disabled", False) or not getattr(props, "visible", True):
            return "disabled or hidden"
        return value_problem(handle, message.updates["value"])

    def _check_update(self, client_id: int, message: vm.GuiUpdateMessage) -> str | None:
        handle = self.gui._gui_input_handle_from_uuid.get(message.uuid)
        if handle is None and self._own_handle(client_id, message.uuid) is not None:
            return None  # judged on the browser's own connection; unknown to viser's here
        if handle is None or handle._impl.removed:
            return f"no control {message.uuid!r}"
        label = getattr(handle._impl.props, "label", message.uuid)
        if set(message.updates) != {"value"}:
            names = ", ".join(sorted(map(str, message.updates)))
            return f"{label!r}: only 'value' may be set, not {names}"
        if self.role_of(client_id) != EDITOR and message.uuid not in self._stop_uuids:
            return f"{label!r}: read-only viewer"
        if not self._usable(handle, self.gui):
            return f"{label!r} is disabled or hidden"
        problem = value_problem(handle, message.updates["value"])
        if problem is None:
            return None
        self._put_back(client_id, handle, f"{label}: {problem}")
        return f"{label!r}: {problem}"

    def _put_back(self, client_id: int, handle: Any, text: str) -> None:
        """Tell an editor their typed value was refused and show the control's value again.

        The browser box would otherwise keep showing the refused value (e.g. sx = 60 on a
        0-50.8 slider) while the results are for the value the server kept.
        """
        client = self.server.get_clients().get(client_id)
        if client is None or self.role_of(client_id) != EDITOR:
            return
        client.add_notification(
            "Value refused",
            f"{text}; kept {handle.value!r}",
            color="yellow",
            auto_close_seconds=8.0,
        )
        client._websock_connection.queue_message(
            vm.GuiUpdateMessage(handle._impl.uuid, {"value": handle.value})
        )

    def _check_upload_start(
        self, client_id: int, message: vm.FileTransferStartUpload
    ) -> str | None:
        handle = self.gui._gui_input_handle_from_uuid.get(message.source_component_uuid)
        if not isinstance(handle, viser.GuiUploadButtonHandle) or not self._usable(
            handle, self.gui
        ):
            return "upload to no enabled upload button"
        if self.role_of(client_id) != EDITOR:
            return "upload from a read-only viewer"
        size, parts = message.size_bytes, message.part_count
        if not (isinstance(size, int) and 0 <= size <= self.max_upload_bytes):
            limit = self.max_upload_bytes / 2**20
            self._tell(client_id, f"{message.filename!r} is larger than {limit:g} MiB")
            return f"upload of {size} bytes (at most {self.max_upload_bytes})"
        # viser's browser client sends 512 KiB parts: no more parts than that needs.
        if not (isinstance(parts, int) and 0 <= parts <= size // UPLOAD_PART_BYTES + 1):
            return f"upload of {size} bytes in {parts} parts"
        with self._lock:
            busy = any(u.client_id == client_id for u in self._uploads.values())
            if not busy:
                self._uploads[message.transfer_uuid] = _Upload(client_id, size)
        if busy:
            self._tell(client_id, "one upload at a time: wait for the one under way")
            return "a second upload while one is unfinished"
        return None

    def _tell(self, client_id: int, text: str) -> None:
        """Tell a browser why its upload was refused (the only refusal a user can cause)."""
        client = self.server.get_clients().get(client_id)
        if client is not None:
            client.add_notification("Upload refused", text, color="yellow", auto_close_seconds=10.0)

    def _check_upload_part(self, client_id: int, message: vm.FileTransferPart) -> str | None:
        with self._lock:
            upload = self._uploads.get(message.transfer_uuid)
            if upload is None or upload.client_id != client_id:
                return "upload part for no upload of this browser"
            upload.received += len(message.content)
            if upload.received > upload.declared:
                del self._uploads[message.transfer_uuid]
                self.gui._current_file_upload_states.pop(message.transfer_uuid, None)
                return f"upload parts beyond the {upload.declared} bytes declared"
            if upload.received == upload.declared:
                del self._uploads[message.transfer_uuid]
        return None

    def _usable(self, handle: Any, gui: Any) -> bool:
        """Return True when ``handle`` is enabled and it and every folder around it visible.

        ``gui`` is the GUI the handle belongs to (the shared one or a browser's own).
        """
        props = handle._impl.props
        if getattr(props, "disabled", False) or not getattr(props, "visible", True):
            return False
        container_id = handle._impl.parent_container_id
        for _ in range(64):  # nesting depth bound: a cycle cannot hang the event loop
            container = gui._container_handle_from_uuid.get(container_id)
            if container is None or container_id == "root":
                return True
            impl = getattr(container, "_impl", None)
            if impl is None:  # a tab: its group carries the visibility
                container = getattr(container, "_parent", None)
                impl = getattr(container, "_impl", None)
                if impl is None:
                    return True
            if not getattr(impl.props, "visible", True):
                return False
            container_id = impl.parent_container_id
        return False

    # --- logging --------------------------------------------------------------------------

    def _log_drop(self, client_id: int, message: infra.Message, reason: str) -> None:
        with self._lock:
            log = self._logs.setdefault(client_id, _ClientLog())
            log.dropped += 1
            log.reasons.add(reason.split(":", 1)[0])
            first = not log.first_logged
            log.first_logged = True
        if first:
            _LOG.warning(
                "browser %d: dropped %s (%s); further drops from it are counted, not logged",
                client_id,
                type(message).__name__,
                reason,
            )

    def dropped(self, client_id: int) -> int:
        """Return how many messages of ``client_id`` were dropped so far."""
        with self._lock:
            log = self._logs.get(client_id)
            return 0 if log is None else log.dropped

    def _forget(self, connection: infra.WebsockClientConnection) -> None:
        client_id = connection.client_id
        with self._lock:
            log = self._logs.pop(client_id, None)
            for uuid in [u for u, up in self._uploads.items() if up.client_id == client_id]:
                del self._uploads[uuid]
        if log is not None and log.dropped > 1:
            _LOG.warning("browser %d left; %d of its messages were dropped", client_id, log.dropped)


def value_problem(handle: Any, value: object) -> str | None:
    """Return why ``value`` is not acceptable for ``handle``, None when it is."""
    checker = _CHECKERS.get(type(handle))
    if checker is None:
        for kind, check in _CHECKERS.items():
            if isinstance(handle, kind):
                checker = check
                break
    if checker is None:
        return f"a {type(handle).__name__} takes no value from browsers"
    return checker(handle._impl.props, value)


def _is_number(value: object) -> bool:
    return (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(float(value))
    )


def _in_bounds(value: float, lo: float | None, hi: float | None) -> bool:
    return (lo is None or value >= lo) and (hi is None or value <= hi)


def _number(props: Any, value: object) -> str | None:
    if not _is_number(value):
        return f"{value!r} is not a finite number"
    assert isinstance(value, (int, float))
    if not _in_bounds(float(value), props.min, props.max):
        return f"{value!r} is outside [{props.min}, {props.max}]"
    return None


def _vector(props: Any, value: object, n: int) -> str | None:
    if not (isinstance(value, (list, tuple)) and len(value) == n):
        return f"{value!r} is not {n} numbers"
    lo = props.min if props.min is not None else (None,) * n
    hi = props.max if props.max is not None else (None,) * n
    for v, a, b in zip(value, lo, hi, strict=True):
        if not _is_number(v) or not _in_bounds(float(v), a, b):
            return f"{value!r} is not {n} finite numbers within [{props.min}, {props.max}]"
    return None


def _choice(props: Any, value: object) -> str | None:
    if not (isinstance(value, str) and value in props.options):
        return f"{value!r} is not one of the options"
    return None


def _text(_props: Any, value: object) -> str | None:
    if not (isinstance(value, str) and len(value) <= MAX_TEXT_CHARS):
        return f"not a text of at most {MAX_TEXT_CHARS} characters"
    return None


def _flag(_props: Any, value: object) -> str | None:
    return None if isinstance(value, bool) else f"{value!r} is not true or false"


def _press(_props: Any, value: object) -> str | None:
    return None if value is True else f"a button press is true, not {value!r}"


_CHECKERS: dict[type, Callable[[Any, object], str | None]] = {
    viser.GuiButtonHandle: _press,
    viser.GuiSliderHandle: _number,
    viser.GuiNumberHandle: _number,
    viser.GuiCheckboxHandle: _flag,
    viser.GuiDropdownHandle: _choice,
    viser.GuiButtonGroupHandle: _choice,
    viser.GuiTextHandle: _text,
    viser.GuiVector2Handle: lambda props, value: _vector(props, value, 2),
    viser.GuiVector3Handle: lambda props, value: _vector(props, value, 3),
}
