"""Loop statistics (wake-up latency p99, overruns, missed ticks, real-time grants) and the recorder's status."""

from __future__ import annotations

import math

from rich.table import Table
from rich.text import Text
from textual.widgets import Static

from hopperd.tui.model import ConsoleState


def _us(v: float) -> str:
    return "--" if math.isnan(v) else f"{v:.0f} µs"


class LoopStats(Static):
    """Latency p99 and overruns from the telemetry, the recorder from the last status poll."""

    DEFAULT_CSS = """
    LoopStats { height: auto; width: 100%; }
    """

    def __init__(self, state: ConsoleState, **kw) -> None:
        super().__init__(**kw)
        self.state = state

    def refresh_stats(self) -> None:
        s = self.state
        tel = s.telemetry or {}
        status = s.status or {}
        stale = s.stale()
        table = Table.grid(padding=(0, 1))
        table.add_column(style="bold")
        table.add_column()
        table.add_row("wake p99", "--" if stale else _us(s.latency_p99_us()))
        table.add_row("comp p99", "--" if stale else _us(s.compute_p99_us()))
        ovr, missed = tel.get("overruns"), tel.get("missed")
        ovr_text = "--" if stale or ovr is None else f"{ovr} ovr / {missed} missed"
        table.add_row("overruns", Text(ovr_text, style="bold red" if (ovr or 0) > 0 and not stale else ""))
        rt = status.get("realtime") or {}
        if rt:
            denied = [k for k, v in rt.items() if not v]
            table.add_row("rt", Text("granted" if not denied else "DENIED " + ",".join(denied),
                                     style="" if not denied else "bold yellow"))
        table.add_row("rec", self.recorder_text())
        self.update(table)

    def recorder_text(self) -> Text:
        rec = (self.state.status or {}).get("recording")
        if not rec:
            return Text("--")
        if rec.get("active"):
            lost = rec.get("rows_lost", 0)
            return Text(f"● REC {rec.get('rows_written', 0)} rows" + (f", {lost} LOST" if lost else ""),
                        style="bold red" if lost else "bold green")
        if not rec.get("alive", False):
            return Text("off (no recorder)", style="dim")
        return Text("○ not recording", style="dim")
