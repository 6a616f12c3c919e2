"""The Python API for people and scripts: simulate(config, controller, duration, seed) -> Trace.

The controller is any callable `controller(sample) -> i_set [A]` called once per control tick
with the raw `hal.types.Sample` of the previous tick; the drive is enabled throughout. The
trace is recorded by the compiled kernel (one call per tick), so the Python glue per tick is
the controller call, one store and the sample refresh.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from sim_backend.physics import kernel
from sim_backend.physics import layout as L
from sim_backend.physics.machine import SimMachine, entry_point


@dataclass
class Trace:
    """One run, one row per control tick (row 0 = the initial state), SI units."""

    t: np.ndarray
    x_h: np.ndarray
    x_f: np.ndarray
    v_h: np.ndarray
    v_f: np.ndarray
    phi: np.ndarray
    x_bs: np.ndarray
    f_cable: np.ndarray
    f_grf: np.ndarray
    i_cmd: np.ndarray
    i_act: np.ndarray
    phase: np.ndarray | None = None  # controller phase per tick, when a phase_of callable was given
    seed: int = 0
    meta: dict = field(default_factory=dict)

    @classmethod
    def from_rows(cls, rec: np.ndarray, phase, seed: int, meta: dict) -> "Trace":
        cols = {name: np.ascontiguousarray(rec[:, j]) for j, name in enumerate(kernel.TRACE_COLUMNS)}
        return cls(**cols, phase=phase, seed=seed, meta=meta)

    def arrays(self) -> dict[str, np.ndarray]:
        """The recorded columns by name (and phase when present)."""
        out = {name: getattr(self, name) for name in kernel.TRACE_COLUMNS}
        if self.phase is not None:
            out["phase"] = self.phase
        return out


def simulate(config, controller: Callable, duration: float, seed: int | None = None, *,
             phase_of: Callable[[], int] | None = None, machine: SimMachine | None = None) -> Trace:
    """Run the simulated machine in lock-step with `controller` for `duration` seconds.

    `phase_of()` (optional) is called after each controller call and its integer result is
    recorded as the trace's phase. `machine` lets a caller pass a prepared SimMachine (a
    special initial pose, injected faults); it is then used as it is, without reset.
    """
    m = machine if machine is not None else SimMachine(config, seed)
    n = int(round(duration / m.dt))
    rec = np.empty((n + 1, len(kernel.TRACE_COLUMNS)))
    phase = np.zeros(n + 1, dtype=np.int16) if phase_of is not None else None
    ba, pa, mv, s = m.ba, m.pa, m.mv, m.sample
    mv[L.B_ENABLE] = 1.0
    _record_initial(m, rec)
    step = entry_point(kernel.tick_record, ba, pa, rec, 0)
    fill = m._fill
    i_set = L.B_I_SET
    for k in range(1, n + 1):
        mv[i_set] = controller(s)
        if phase is not None:
            phase[k] = phase_of()
        step(ba, pa, rec, k)
        fill()
    meta = {"duration": duration, "dt": m.dt, "drivetrain": config.sim.drivetrain}
    return Trace.from_rows(rec, phase, m.seed, meta)


def _record_initial(m: SimMachine, rec: np.ndarray) -> None:
    b = m.ba[0]
    for j, name in enumerate(kernel.TRACE_COLUMNS):
        rec[0, j] = b["i_set" if name == "i_cmd" else name]
