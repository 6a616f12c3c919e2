"""Scrolling plots of the last seconds of telemetry (textual-plotext): heights and currents."""

from __future__ import annotations

from textual_plotext import PlotextPlot

from hopperd.tui.model import ConsoleState

# series: (history column, label, colour, scale to the display unit)
HEIGHTS = ((1, "x_h", "cyan", 1e3), (2, "x_f", "magenta", 1e3))
CURRENTS = ((3, "i_cmd", "yellow", 1.0), (4, "i_meas", "green", 1.0))


class TracePlot(PlotextPlot):
    """One scrolling plot of a few history columns against loop time."""

    def __init__(self, state: ConsoleState, title: str, series, **kw) -> None:
        super().__init__(**kw)
        self.state = state
        self.title = title
        self.series = series
        self.n_points = 0  # points drawn by the last redraw (the tests read it)
        self._drawn = None

    def redraw(self) -> None:
        stale = self.state.stale()
        hist = self.state.history
        key = (len(hist), hist[-1][0] if hist else None, stale, self.size)
        if key == self._drawn:
            return  # nothing new (e.g. disconnected): no plotext build
        self._drawn = key
        plt = self.plt
        plt.clear_data()
        plt.clear_figure()
        plt.title(self.title + ("  [STALE]" if stale else ""))
        hist = list(self.state.history)
        step = max(1, len(hist) // max(1, 2 * self.size.width))  # braille: 2 dots per column, no more
        hist = hist[::-1][::step][::-1]  # keep the newest sample
        self.n_points = len(hist)
        if hist:
            t_end = hist[-1][0]
            ts = [h[0] - t_end for h in hist]
            for col, label, colour, scale in self.series:
                plt.plot(ts, [h[col] * scale for h in hist], label=label, color="gray" if stale else colour,
                         marker="braille")
            plt.xlim(-self.state.history_s, 0)
        plt.xlabel("t [s]")
        self.refresh()
