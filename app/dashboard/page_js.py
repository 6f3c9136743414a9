"""Scripts run in the dashboard's pages, sent as viser sends its own plotly.js.

viser runs the source of a ``RunJavascriptMessage`` in the page when it arrives. Queued
on the shared GUI (``server.gui``) it reaches every browser, and every browser that
joins later (viser replays it); queued on one browser's GUI (``client.gui``), that page
only. viser has no public call for it: its message queue is private.
"""

from __future__ import annotations

import viser


def run(gui: viser.GuiApi, source: str) -> None:
    """Run the page script ``source`` in ``gui``'s browsers (see the module docstring)."""
    from viser import _messages

    gui._websock_interface.queue_message(_messages.RunJavascriptMessage(source=source))
