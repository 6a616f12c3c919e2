"""`hopperd replay`: run a recording's samples through the controller again and report where commands differ.

The same RtLoop code runs in lock-step on a ReplayBackend; the recorded lifecycle (home,
start, stop, experiment (its name from /events), e-stop, reset) and parameter changes are
re-issued at the ticks they took effect, so an unchanged controller reproduces the recorded commands bit for bit and a
changed
one shows exactly where it departs.
"""

from __future__ import annotations

from dataclasses import dataclass

import msgspec
import numpy as np

from control.params import Controller
from control.row import ROW_COLUMNS
from hopperd import config as cfgmod
from hopperd.config_check import Problems, check_struct, struct_info, without_removed
from hopperd.runtime import experiment
from hopperd.runtime.lifecycle import Mode
from hopperd.runtime.mailbox import Mailbox, Verb
from hopperd.runtime.ring import TickRing
from hopperd.runtime.rt_loop import RtLoop
from logs.reader import Recording, RecordingError, time_window
from logs.replay import ReplayBackend

# (recorded mode before, recorded mode after) → the request that caused it (loop-made transitions are absent)
_CAUSE = {
    (Mode.IDLE, Mode.HOMING): Verb.HOME,
    (Mode.READY, Mode.HOMING): Verb.HOME,
    (Mode.READY, Mode.RUNNING): Verb.START,
    (Mode.RUNNING, Mode.STOPPING): Verb.STOP,
    # a manoeuvre that ends stops as a stop request in that tick does (hopperd.runtime.rt_loop): re-issued as one
    (Mode.READY, Mode.EXPERIMENT): Verb.EXPERIMENT,
    (Mode.EXPERIMENT, Mode.STOPPING): Verb.STOP,
    (Mode.HOMING, Mode.IDLE): Verb.STOP,
    (Mode.ESTOP, Mode.IDLE): Verb.RESET,
    (Mode.FAULT, Mode.IDLE): Verb.RESET,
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
    note: str = ""

    def report(self) -> str:
        extra = f" ({self.note})" if self.note else ""
        if not self.differing:
            return f"replayed {self.rows} ticks: commands identical to the recording{extra}"
        return (
            f"replayed {self.rows} ticks: {self.differing} commands differ; first at row {self.first_diff_row} "
            f"(t = {self.t[self.first_diff_row]:.3f} s), largest difference {self.max_abs_diff:.4g} A{extra}"
        )


def config_of(rec: Recording) -> cfgmod.Config:
    _ = rec.topics  # reads the file (metadata included)
    meta = rec.metadata.get("hopperd", {})
    if "config_yaml" not in meta:
        raise RecordingError(f"{rec.path}: no hopperd config in the metadata")
    import yaml

    # a recording of an older hopperd: keys and sections added since (foxglove, say) take today's defaults,
    # removed ones are dropped
    recorded = yaml.load(meta["config_yaml"], Loader=cfgmod._Loader)
    if isinstance(recorded, dict):
        cal = recorded.get("calibration")
        old = [c for c in ("load_cell_dt", "load_cell_grf") if isinstance(cal, dict) and "k_num" in (cal.get(c) or {})]
        if old:  # its load-cell voltages follow a law today's cannot express: replayed, every force would be wrong
            raise RecordingError(
                f"{rec.path}: recorded with (3.4)/(3.8) read as printed (calibration.{old[0]}.k_num, a slope through "
                "zero); today's law reads them as the calibration fits they are (u_zero), so the recorded load-cell "
                "voltages would replay as other forces. Replay it with a hopperd from before that change (it was "
                f"recorded by hopperd {meta.get('version', '?')})"
            )
        recorded = cfgmod.merge(cfgmod.default_dict(), without_removed(recorded))
    return cfgmod.from_dict(recorded, str(rec.path))


def _controller(params: dict, changes: dict) -> Controller:
    """A recorded controller parameter set with the replay's `controller.*` changes on top (ConfigError if invalid).

    Keys added since the recording was made take today's defaults."""
    data = cfgmod.merge(
        cfgmod.merge(cfgmod.default_dict()["controller"], params), cfgmod.nest(changes).get("controller", {})
    )
    problems = Problems()
    check_struct("controller", data, struct_info(Controller), problems)
    if problems:
        raise cfgmod.ConfigError(problems.as_list(), "replay --set", problems.total)
    return msgspec.convert(data, Controller)


def check_changes(changes: dict) -> None:
    """Refuse (ConfigError) a change that is not a valid `controller.*` key and value, before any file is read."""
    problems = Problems()
    for key in changes:
        if not str(key).startswith("controller."):
            problems.add(f"{key}: only controller.* parameters can be changed in a replay")
    if problems:
        raise cfgmod.ConfigError(problems.as_list(), "replay --set", problems.total)
    _controller(cfgmod.default_dict()["controller"], changes)


def replay(
    path, changes: dict | None = None, t_start: float | None = None, duration: float | None = None
) -> ReplayResult:
    """Replay `path` (optionally a time window of it) with `changes` ({"controller.k": v}) applied."""
    changes = changes or {}
    check_changes(changes)
    rec = Recording(path)
    state = rec.state()
    if not state:
        raise RecordingError(f"{path}: no /state messages")
    cfg = config_of(rec)
    params = [d["controller"] for _, _, d in rec.messages("/params")]
    if t_start is not None or duration is not None:
        keep = time_window(path, state["t"], t_start, duration)
        state = {k: v[keep] for k, v in state.items()}
    backend = ReplayBackend(state)
    box = Mailbox(create=True)
    ring = TickRing(None, ROW_COLUMNS, capacity=64, create=True)
    try:
        ctl = _controller(params[0], changes) if params else cfgmod.replace(cfg, changes).controller
        cfg = msgspec.structs.replace(cfg, controller=ctl)
        loop = RtLoop(cfg, backend, box, ring)
        loop.n = int(state["tick"][0])  # the recorded tick count: in virtual time the loop's clock is n * dt
        modes = state["mode"].astype(int)
        pseq = state["params_seq"].astype(int)
        estop = state["estop"].astype(int)
        first = Mode(modes[0])
        note = ""
        manoeuvres = iter(experiment.begun(rec.events()))  # the names of the EXPERIMENT requests, in order
        if first == Mode.EXPERIMENT:
            raise RecordingError(
                f"{path}: the recording (or the window) starts in EXPERIMENT: the manoeuvre's start is not in it"
            )
        if first in (Mode.HOMING, Mode.RUNNING, Mode.STOPPING):
            loop._enter(first, float(state["t"][0]))
        else:
            loop.mode = first
        if first != Mode.IDLE and first != Mode.HOMING:
            note = (
                f"the recording starts in {first.name}, after homing: the tare and the estimator's state are "
                "not in the file, so small differences are expected"
            )
        prev_mode, prev_estop, p0 = Mode(modes[0]), estop[0], pseq[0]
        applied = p0
        for k in range(backend.n):
            m = Mode(modes[k])
            # re-issue what took effect in this tick, in the order the loop handles it
            if estop[k] != prev_estop:
                box.request_estop()
            if pseq[k] != applied and pseq[k] - p0 < len(params):
                box.post(Verb.SET_PARAMS, msgspec.json.encode(_controller(params[pseq[k] - p0], changes)))
                applied = pseq[k]
            elif m != prev_mode and (prev_mode, m) in _CAUSE and loop.mode == prev_mode:
                verb = _CAUSE[(prev_mode, m)]
                box.post(verb, next(manoeuvres, "").encode() if verb == Verb.EXPERIMENT else b"")
            prev_mode, prev_estop = m, estop[k]
            t_ns = int(round(state["t"][k] * 1e9))
            loop.tick(t_ns, t_ns - int(round(state["wake_us"][k] * 1e3)))
        recorded, replayed = state["i_set"], backend.i_set
        same = (recorded == replayed) | (np.isnan(recorded) & np.isnan(replayed))
        bad = np.nonzero(~same)[0]
        diff = np.abs(recorded - replayed)
        return ReplayResult(
            rows=backend.n,
            differing=len(bad),
            first_diff_row=int(bad[0]) if len(bad) else None,
            max_abs_diff=float(np.nanmax(diff)) if len(bad) else 0.0,
            i_set_recorded=recorded,
            i_set_replayed=replayed,
            t=state["t"],
            note=note,
        )
    finally:
        ring.close()
        box.close()
