"""Messages the link posts to the app and the widgets post upwards (Textual style: widgets talk in messages)."""

from __future__ import annotations

from textual.message import Message


class LinkChanged(Message):
    """The subscription connected or was lost."""

    def __init__(self, connected: bool, detail: str) -> None:
        super().__init__()
        self.connected, self.detail = connected, detail


class DaemonEvent(Message):
    """One event of the daemon's event log (fault, transition, parameter change, operator action)."""

    def __init__(self, event: dict) -> None:
        super().__init__()
        self.event = event


class ActionRequested(Message):
    """A button asks the app to run one of its actions (start, stop, estop, ...)."""

    def __init__(self, action: str) -> None:
        super().__init__()
        self.action = action


class ParamsSubmitted(Message):
    """The parameter panel's edited values, to be confirmed and sent."""

    def __init__(self, changes: dict) -> None:
        super().__init__()
        self.changes = changes


class ParamsReloadRequested(Message):
    """The parameter panel wants the daemon's current values again (drops unsent edits)."""
