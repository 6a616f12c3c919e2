"""A `hal.Backend` that plays the raw samples of a recording back, one per `write` (lock-step)."""

from __future__ import annotations

import numpy as np

from hal.backend import Backend
from hal.types import Capabilities, Command, Sample

_INT_SLOTS = {"seq", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "enc_m", "status", "code"}


class ReplayBackend(Backend):
    """Feeds `state["raw_*"]` rows in order; records every command written for comparison."""

    capabilities = Capabilities(name="replay", lockstep=True, device_watchdog=False)

    def __init__(self, state: dict[str, np.ndarray]):
        self.cols = {n: state[f"raw_{n}"] for n in Sample.__slots__ if f"raw_{n}" in state}
        self.n = len(next(iter(self.cols.values()))) if self.cols else 0
        self.k = 0
        self.sample = Sample()
        self.i_set = np.zeros(self.n)
        self.enable = np.zeros(self.n, bool)
        self._load(0)

    def _load(self, k: int) -> None:
        s = self.sample
        for name, col in self.cols.items():
            v = col[k] if k < self.n else col[-1]
            if name == "ready":
                s.ready = bool(v)
            elif name in _INT_SLOTS:
                setattr(s, name, int(v) if v == v else 0)
            else:
                setattr(s, name, float(v))

    @property
    def done(self) -> bool:
        return self.k >= self.n

    def open(self) -> None:
        pass

    def read(self) -> Sample:
        return self.sample

    def write(self, cmd: Command) -> None:
        if self.k < self.n:
            self.i_set[self.k] = cmd.i_set
            self.enable[self.k] = cmd.enable
        self.k += 1
        self._load(self.k)

    def close(self) -> None:
        pass
