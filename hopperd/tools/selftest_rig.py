"""What the self-test scenarios share: the simulated rig behind the bridge firmware, the operator console watching it,
the verdict record and readings of its recording."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from control.row import Mode
from hopperd.client import DaemonError
from hopperd.tools.harness import Daemon, Faulted
from logs.reader import Recording


@dataclass
class Result:
    name: str
    ok: bool
    summary: str
    figures: dict = field(default_factory=dict)
    detail: str = ""  # why a scenario broke: the full error with the daemon's log tail
    host_stalled: str = ""  # set when a timing FAULT is explained by the host's own stall over the same run
    causes: tuple[str, ...] = ()  # the timing causes (hopperd.timing.TIMING_FAULTS) of the FAULTs it saw

    def line(self) -> str:
        verdict = "SKIP" if self.host_stalled else "PASS" if self.ok else "FAIL"
        return f"{verdict} {self.name}: {self.summary}" + (f" [{self.host_stalled}]" if self.host_stalled else "")


# The rigs the scenario running now started (their daemon logs explain a scenario that broke).
RIGS: list[Rig] = []
# The clock of the scenario running now (selftest.run sets it).
CLOCK = {"wallclock": True}
# Which bridge the scenario running now goes through (selftest.run sets it): the firmware's host build on a pty
# (no sets), or the myRIO program's ARM build under qemu over UDP (MYRIO_SETS).
BRIDGE: dict[str, tuple[str, ...]] = {"sets": ()}
MYRIO_SETS = ("hal.serial.port=sim-myrio", "hal.serial.setpoint=analog")


class Rig:
    """One daemon on the simulated rig behind the bridge firmware, with its recording directory; on the wall
    clock (`CLOCK["wallclock"]`, the lab PC's HIL) or in virtual time (the board one period per frame)."""

    def __init__(self, workdir: Path, *sets: str, socket_dir: Path | None = None):
        self.dir = Path(workdir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.rec_dir = self.dir / "rec"
        self.d = Daemon(
            self.dir,
            "recording.enabled=true",
            f"recording.directory={self.rec_dir}",
            *BRIDGE["sets"],
            *sets,
            extra_args=("--bridge",),
            socket_dir=socket_dir,
            wallclock=CLOCK["wallclock"],
        )
        RIGS.append(self)  # only a rig whose daemon came up has one to close (a start that fails says why itself)

    def t(self) -> float:
        return self.d.status()["telemetry"]["t"]

    def hop_for(self, seconds: float) -> None:
        t0 = self.t()
        self.d.wait_for(lambda: self.t() >= t0 + seconds, seconds + 60, f"{seconds} s of hopping", poll=0.05)

    def begin(self, note: str) -> None:
        self.d.call("record", action="start", note=note)
        self.d.home()
        self.d.request("start")

    def finish(self) -> Recording:
        d = self.d
        if d.status()["mode"] == "RUNNING":
            d.call("stop")
            d.wait_mode("READY", 20)
        d.call("record", action="stop")
        d.wait_for(lambda: not d.status()["recording"]["active"], 20, "recording closed")
        files = sorted(self.rec_dir.glob("*.mcap"))
        return Recording(files[-1])

    def end(self) -> tuple[str, Recording]:
        """The mode the run ended in, and its recording (a latched FAULT is reset first to close it)."""
        st = self.d.status()
        mode = st["mode"]
        if mode == "FAULT":
            try:
                self.d.call("reset")
            except DaemonError:
                pass  # refused: the status below says why
            after = self.d.wait_for(lambda: (s := self.d.status())["mode"] in ("IDLE", "FAULT") and s, 5, "reset")
            if after["mode"] == "FAULT":  # faulted again at once: said with its reason (the SKIP rule reads it)
                raise Faulted(
                    "FAULT",
                    f"{st['fault_reason']}; after the reset: {after['fault_reason']}",
                    self.d.log()[-3000:],
                    st.get("fault_cause", "") or after.get("fault_cause", ""),
                )
        return mode, self.finish()

    def close(self) -> None:
        self.d.close()


class ConsoleWatcher:
    """The operator console (the real Textual app, headless under its pilot) attached to the daemon
    for the length of a scenario, in a thread of its own; records what the operator would have seen."""

    def __init__(self, socket_path: str):
        import threading

        self.socket_path = socket_path
        self.stop = threading.Event()
        self.modes: set[str] = set()
        self.phases: set[int] = set()
        self.n_rx = self.n0 = 0
        self.t_first: float | None = None
        self.t_last = 0.0
        self.error = ""
        self.thread = threading.Thread(target=self._run, name="selftest-console", daemon=True)

    def _run(self) -> None:
        import asyncio

        try:
            asyncio.run(self._session())
        except Exception as exc:  # noqa: BLE001 - reported in the scenario's verdict
            self.error = f"{type(exc).__name__}: {exc}"

    async def _session(self) -> None:
        from hopperd.tui.app import HopperConsole

        app = HopperConsole(self.socket_path)
        async with app.run_test(size=(80, 24)) as pilot:
            while not self.stop.is_set():
                await pilot.pause(0.05)
                st = app.state
                self.modes.add(st.mode)
                self.phases |= set(st.phases_seen)
                if st.n_rx and self.t_first is None:
                    self.t_first, self.n0 = time.monotonic(), st.n_rx
                self.n_rx, self.t_last = st.n_rx, time.monotonic()

    def __enter__(self) -> ConsoleWatcher:
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self.thread.join(10)

    def rate(self) -> float:
        """Telemetry lines per second the console received."""
        if self.t_first is None or self.t_last <= self.t_first:
            return 0.0
        return (self.n_rx - self.n0) / (self.t_last - self.t_first)


def state(rec: Recording) -> dict:
    return rec.state()


def consecutive(st: dict) -> tuple[bool, int]:
    seq = st["seq"].astype(np.int64)
    gaps = int(np.sum(np.diff(seq) - 1))
    return gaps == 0, gaps


def running(st: dict) -> dict:
    keep = st["mode"] == Mode.RUNNING
    return {k: v[keep] for k, v in st.items()}


# ----------------------------------------------------------------------------- scenarios
def fault_summary(rec: Recording) -> str:
    """The recorded fault reasons, for a summary line (empty when there were none)."""
    faults = [e["message"] for e in rec.events() if e["kind"] == "fault"]
    return f"; FAULT: {' | '.join(faults)}" if faults else ""


def fault_causes(rec: Recording) -> tuple[str, ...]:
    """The timing causes of the recorded faults (each fault event carries its code's; '' for any other)."""
    return tuple(c for e in rec.events() if e["kind"] == "fault" and (c := e.get("cause", "")))
