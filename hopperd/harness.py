"""Run the real daemon as a subprocess on the simulated test bed and talk to it over its socket (tests, selftest)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from hopperd.client import Client, DaemonError


# This shared 2-core VM stalls whole processes for several ms now and then (cyclictest max 1.7 ms
# under load; 9 ms seen): the rig's 5 ms freshness limits would turn those into FAULTs that have
# nothing to do with what a test checks. The fault logic itself is the same at any threshold.
# A stall of N ticks ends in a burst of N samples: the sequence-gap and device-time-step limits
# follow the stale limit (50 ticks = 50 ms) together.
TOLERANT = ("safety.stale_ticks=50", "safety.max_seq_gap=50", "safety.max_sample_age=0.05",
            "sim.device.link_timeout=0.05", "sim.watchdog_timeout=0.05", "loop.heartbeat_timeout=0.25")


class Daemon:
    def __init__(self, tmp_path, *sets: str, extra_args: tuple[str, ...] = (), socket_dir=None, tolerant: bool = True):
        tmp_path = Path(tmp_path)
        self.socket = str(Path(socket_dir or tmp_path) / "hopperd.sock")
        self.log_path = tmp_path / "daemon.log"
        args = [sys.executable, "-m", "hopperd", "run", "--sim", "--socket", self.socket, *extra_args]
        for s in (TOLERANT if tolerant else ()) + sets:
            args += ["--set", s]
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT)
        self.wait_for(lambda: self._up(), 60, "daemon socket")

    def _up(self) -> bool:
        if self.proc.poll() is not None:
            raise RuntimeError(f"daemon exited {self.proc.returncode}:\n{self.log()}")
        if not os.path.exists(self.socket):
            return False
        try:
            self.call("status")
            return True
        except DaemonError:
            return False

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def call(self, cmd: str, **args) -> dict:
        with Client(self.socket, timeout=10) as c:
            return c.call(cmd, **args)

    def status(self) -> dict:
        return self.call("status")

    def wait_for(self, pred, timeout: float, what: str, poll: float = 0.005):
        """Poll a condition with a bounded timeout (the condition, not the sleep, decides)."""
        t_end = time.monotonic() + timeout
        while True:
            v = pred()
            if v:
                return v
            if time.monotonic() > t_end:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}\n--- daemon log ---\n{self.log()[-3000:]}")
            time.sleep(poll)

    def wait_mode(self, mode: str, timeout: float = 20.0) -> dict:
        return self.wait_for(lambda: (s := self.status())["mode"] == mode and s, timeout, f"mode {mode}")

    def home(self) -> None:
        self.call("home")
        self.wait_mode("READY")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
