"""The event log pane: faults, transitions, parameter changes and operator actions, newest last."""

from __future__ import annotations

import time

from rich.text import Text
from textual.widgets import RichLog

# kind → (tag, style): the tag says it without colour
KIND_STYLE = {
    "fault": ("FAULT ", "bold white on red"),
    "transition": ("MODE  ", "cyan"),
    "params": ("PARAM ", "bold magenta"),
    "operator": ("OPER  ", "bold"),
    "daemon": ("DAEMON", ""),
    "recording": ("REC   ", "green"),
    "recorder": ("REC   ", "green"),
    "console": ("TUI   ", "dim"),
    "refused": ("REFUSE", "bold yellow"),
    "error": ("ERROR ", "bold red"),
}


class EventLog(RichLog):
    """Appends one line per event; keeps the text of each line for whoever asks (e.g. tests)."""

    DEFAULT_CSS = """
    EventLog { height: 1fr; border: round $primary-darken-2; overflow-x: hidden; }
    """

    def __init__(self, **kw) -> None:
        super().__init__(wrap=True, markup=False, max_lines=1000, **kw)
        self.border_title = "events"
        self.lines_text: list[str] = []
        self._seen: set = set()  # daemon events already shown (the history is fetched again on reconnect)

    def add(self, event: dict) -> None:
        if "t_wall" in event:
            key = (event["t_wall"], event.get("kind"), event.get("message"))
            if key in self._seen:
                return
            self._seen.add(key)
        kind = str(event.get("kind", "?"))
        tag, style = KIND_STYLE.get(kind, (kind[:6].upper().ljust(6), ""))
        if "estop" in str(event.get("message", "")):
            style = "bold white on red"
        t_wall = event.get("t_wall") or time.time()
        stamp = time.strftime("%H:%M:%S", time.localtime(t_wall))
        message = str(event.get("message", ""))
        self.lines_text.append(f"{stamp} {tag} {message}")
        self.write(Text.assemble((stamp + " ", "dim"), (tag, style), " " + message))
