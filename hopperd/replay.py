"""`hopperd replay`: run a recording's samples through the controller again and report where commands differ.

The same RtLoop code runs in lock-step on a ReplayBackend; the recorded lifecycle (home,
start, stop, e-stop, reset) and parameter changes are re-issued at the ticks they took
effect, so an unchanged controller reproduces the recorded commands bit for bit and a changed
one shows exactly where it departs.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np

from hopperd import config as cfgmod
from hopperd.lifecycle import Mode
from hopperd.mailbox import I, Mailbox, Verb
from hopperd.ring import TickRing
from hopperd.rt_loop import ROW_COLUMNS, RtLoop
from logs.reader import Recording
from logs.replay import ReplayBackend

# (recorded mode before, recorded mode after) → the request that caused it (loop-made transitions are absent)
_CAUSE = {
    (Mode.IDLE, Mode.HOMING): Verb.HOME, (Mode.READY, Mode.HOMING): Verb.HOME,
    (Mode.READY, Mode.RUNNING): Verb.START, (Mode.RUNNING, Mode.STOPPING): Verb.STOP,
    (Mode.HOMING, Mode.IDLE): Verb.STOP, (Mode.ESTOP, Mode.IDLE): Verb.RESET, (Mode.FAULT, Mode.IDLE): Verb.RESET,
}


@dataclass
class ReplayResult:
    rows: int
    differing: int
    first_diff_row: int | None
    max_abs_diff: float
    i_set_recorded: np.ndarray
    i_set_replayed: np.ndarray
    t: np.ndarray

    def report(self) -> str:
        if not self.differing:
            return f"replayed {self.rows} ticks: commands identical to the recording"
        return (f"replayed {self.rows} ticks: {self.differing} commands differ; first at row {self.first_diff_row} "
                f"(t = {self.t[self.first_diff_row]:.3f} s), largest difference {self.max_abs_diff:.4g} A")


def config_of(rec: Recording) -> cfgmod.Config:
    rec.messages(None)
    meta = rec.metadata.get("hopperd", {})
    if "config_yaml" not in meta:
        raise ValueError(f"{rec.path}: no hopperd config in the metadata")
    import yaml

    return cfgmod.from_dict(yaml.load(meta["config_yaml"], Loader=cfgmod._Loader), str(rec.path))


def replay(path, changes: dict | None = None, t_start: float | None = None, duration: float | None = None) -> ReplayResult:
    rec = Recording(path)
    state = rec.state()
    cfg = config_of(rec)
    params = [d["controller"] for _, _, d in rec.messages("/params")]
    if changes:
        cfg = cfgmod.replace(cfg, changes)
    if t_start is not None or duration is not None:
        lo = t_start if t_start is not None else -np.inf
        hi = lo + duration if duration is not None else np.inf
        keep = (state["t"] >= lo) & (state["t"] <= hi)
        state = {k: v[keep] for k, v in state.items()}
    backend = ReplayBackend(state)
    box = Mailbox(create=True)
    ring = TickRing(None, ROW_COLUMNS, capacity=64, create=True)
    try:
        loop = RtLoop(cfg, backend, box, ring)
        modes = state["mode"].astype(int)
        pseq = state["params_seq"].astype(int)
        estop = state["estop"].astype(int)
        loop.mode = Mode(modes[0]) if modes[0] != Mode.RUNNING else Mode.READY
        if modes[0] == Mode.RUNNING:
            loop._enter(Mode.RUNNING, 0.0)
        period = loop.period_ns
        prev_mode, prev_pseq, prev_estop = Mode(modes[0]), pseq[0], estop[0]
        for k in range(backend.n):
            m = Mode(modes[k])
            if estop[k] != prev_estop:
                box.request_estop()
            elif pseq[k] != prev_pseq and not changes and pseq[k] - 1 < len(params) + 1:
                idx = min(int(pseq[k]), len(params) - 1)  # /params[0] is the set at start
                box.post(Verb.SET_PARAMS, msgspec.json.encode(params[idx]))
            elif m != prev_mode and (prev_mode, m) in _CAUSE and loop.mode == prev_mode:
                box.post(_CAUSE[(prev_mode, m)])
            prev_mode, prev_pseq, prev_estop = m, pseq[k], estop[k]
            t_ns = int(round(state["t"][k] * 1e9))
            loop.tick(t_ns, t_ns - int(round(state["wake_us"][k] * 1e3)))
            if box.q[I.CMD_ACK] != box.q[I.CMD_SEQ]:
                pass
            _ = period
        recorded = state["i_set"]
        replayed = backend.i_set
        diff = np.abs(recorded - replayed)
        bad = np.nonzero(~((recorded == replayed) | (np.isnan(recorded) & np.isnan(replayed))))[0]
        return ReplayResult(rows=backend.n, differing=len(bad), first_diff_row=int(bad[0]) if len(bad) else None,
                            max_abs_diff=float(np.nanmax(diff)) if len(diff) else 0.0,
                            i_set_recorded=recorded, i_set_replayed=replayed, t=state["t"])
    finally:
        ring.close()
        box.close()
