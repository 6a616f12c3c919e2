"""The control core compiled: control.tick's functions handed to numba and compiled over records of the core's parts,
from the same source the RT loop runs in CPython, and the simulator's loop that steps it with the plant.

`CoreRecords(core)` copies a configured `control.core.ControlCore` into one-element record arrays, one per part (the
core, the estimator, the two moving averages, the safety monitor, the schedule, the PID, the I²t budget, the sample,
the output), with the fields of the part's `__slots__` (integers and flags where the part keeps them); `tick` runs
the compiled `core_tick` on them, `sync` copies them back into the core, so what a compiled run leaves is the core's
state as an interpreted run would leave it. `run_core` is `simulate()`'s loop: the plant's tick (kernel.tick_rec), the
sample it publishes, the compiled tick, the recorded columns, with no Python per tick; it returns at the first fault
latched so that the core puts it in words (ControlCore's fault path), and is called again to go on.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numba.extending import overload, register_jitable

from control.calibration import fsum_exact, fsum_window
from control.core import ControlCore, core_set_truth, core_tick
from control.row import TickOutput
from control.tick import TICK_FUNCTIONS
from hal.types import Sample
from sim_backend.physics.kernel import record_rec, tick_rec

for _fn in TICK_FUNCTIONS:  # compiled where a compiled function calls it; CPython keeps calling the plain function
    register_jitable(_fn)


@overload(fsum_window)
def _fsum_window(xs, n, partials):
    """Compiled, the moving average's rebuild sums with the port of math.fsum (the same bits: its test)."""
    return lambda xs, n, partials: fsum_exact(xs, n, partials)


# The control core's terms a trace keeps, per tick, in the order run_core writes them (TickOutput fields; simulate's
# F_err = F_des - F_dt is derived). A test checks run_core's columns against these names.
CORE_COLUMNS = (
    "f_des",
    "f_dt",
    "f_err_int",
    "k_v",
    "delta_k",
    "i_ff",
    "i_comp",
    "i_pid",
    "i_limit",
    "stall_count",
    "fault",
    "phase",
)

MA_MAX = 1000  # [samples] the moving averages' buffers: the largest window the config allows (load_cell_dt, pid)

# The integer fields of each part (the rest are floats, or flags where the part holds a bool).
_INTS = {
    "ControlCore": {"stall_limit", "fault", "seq_prev"},
    "LegEstimator": {"spike_max", "spike_hold", "rejects", "hold", "spikes"},
    "SafetyMonitor": {"stale_ticks", "max_seq_gap", "last_seq", "repeats", "fault_status", "fault_code"},
    "Schedule": {"phase", "stall_count"},
    "ForcePid": {"in_fall"},
    "ThermalBudget": set(),
    "MovingAverage": {"window", "idx", "count"},
}
_BUFFERS = {"buf", "partials"}  # MovingAverage's lists, fixed-length arrays in the record


def _names(dtype: np.dtype) -> tuple[str, ...]:
    return dtype.names or ()


def _kind_of(v) -> str:
    return "bool" if isinstance(v, bool) else "int" if isinstance(v, int) else "float"


def _numeric_slots(obj) -> list[str]:
    """The slots of a part that hold a number, a flag or a buffer (a core's parameter structs and parts are not)."""
    out = []
    for name in type(obj).__slots__:
        v = getattr(obj, name, None)
        if isinstance(v, (bool, int, float)) or (name in _BUFFERS and isinstance(v, list)):
            out.append(name)
    return out


def _dtype(obj, ints: set[str] | None = None) -> np.dtype:
    """The record type of a part: its numeric slots, flags as bool, int64 where `ints` names them, the rest float64
    (`ints` None: each field as its present value's kind, the tick-row contract's rule for Sample and TickOutput)."""
    types = {"bool": np.bool_, "int": np.int64, "float": np.float64}
    fields: list[tuple] = []
    for name in _numeric_slots(obj):
        v = getattr(obj, name)
        if name in _BUFFERS:
            fields.append((name, np.float64, (MA_MAX,)))
        elif isinstance(v, bool) or ints is None:
            fields.append((name, types[_kind_of(v)]))
        else:
            fields.append((name, np.int64 if name in ints else np.float64))
    return np.dtype(fields, align=True)


def to_record(obj, dtype: np.dtype) -> np.ndarray:
    """A one-element record array holding the part's numeric state (a float field given an int takes it as float;
    an int field given a float is a mistake in _INTS)."""
    a = np.zeros(1, dtype=dtype)
    r = a[0]
    for name in _names(dtype):
        v = getattr(obj, name)
        if name in _BUFFERS:
            if len(v) > MA_MAX:
                raise ValueError(f"a moving-average window of {len(v)} exceeds the compiled buffers' {MA_MAX}")
            r[name][: len(v)] = v
        elif dtype[name] == np.int64 and not isinstance(v, int):
            raise TypeError(f"{type(obj).__name__}.{name} = {v!r} is not an integer")
        else:
            r[name] = v
    return a


def from_record(obj, a: np.ndarray) -> None:
    """Copy a record back into the part (the inverse of `to_record`)."""
    r = a[0]
    for name in _names(a.dtype):
        v = r[name]
        if name in _BUFFERS:
            buf = getattr(obj, name)
            buf[:] = v[: len(buf)].tolist()
        else:
            setattr(obj, name, v.item())


_SAMPLE_DTYPE = _dtype(Sample())
_OUT_DTYPE = _dtype(TickOutput())  # its reason text is not a number: ControlCore keeps it


class CoreRecords:
    """A ControlCore's parts as records, for the compiled tick."""

    def __init__(self, core: ControlCore):
        self.core = core
        self.parts = (
            core,
            core.est,
            core.ma_dt,
            core.ma_pid,
            core.monitor,
            core.schedule,
            core.pid,
            core.thermal,
        )
        self.recs = tuple(to_record(p, _dtype(p, _INTS[type(p).__name__])) for p in self.parts)
        self.sample = np.zeros(1, dtype=_SAMPLE_DTYPE)
        self.out = to_record(core.out, _OUT_DTYPE)

    def sync(self) -> None:
        """Copy the records back into the core's parts and its output."""
        for p, a in zip(self.parts, self.recs, strict=True):
            from_record(p, a)
        from_record(self.core.out, self.out)

    def load_sample(self, s) -> None:
        r = self.sample[0]
        for name in _names(_SAMPLE_DTYPE):
            r[name] = getattr(s, name)

    def tick(self, s, period: float = math.nan) -> None:
        """One compiled tick on sample `s` (its fields copied into the sample record); the output is `self.out`."""
        self.load_sample(s)
        c, e, ma_dt, ma_pid, mon, sched, pid, th = self.recs
        tick_records(c, e, ma_dt, ma_pid, mon, sched, pid, th, self.core.vmc, self.sample, self.out, period)


def compiled_tick(core: ControlCore, s, period: float = math.nan) -> TickOutput:
    """`ControlCore.tick` with the compiled core_tick: the core's state copied into records, one compiled tick,
    copied back (slow: for checking the compiled tick against the interpreted one, tick by tick)."""
    core.apply_pending()
    r = CoreRecords(core)
    r.tick(s, period)
    r.sync()
    core.explain_latched(s)
    return core.out


@njit(cache=True)
def tick_records(ca, ea, mda, mpa, moa, sca, pia, tha, vmc, sa, oa, period):
    """control.core.core_tick on the parts' one-element record arrays."""
    core_tick(ca[0], ea[0], mda[0], mpa[0], moa[0], sca[0], pia[0], tha[0], vmc, sa[0], oa[0], period)


@register_jitable
def sample_from_plant(s, b) -> None:
    """The sample the plant published (its block of the state record) as hal.types.Sample's fields, as
    SimMachine._fill hands it over."""
    s.seq = b.seq
    s.t_dev = b.t
    s.u_pot = b.u_pot
    s.u_lc_dt = b.u_lc_dt
    s.u_lc_grf = b.u_lc_grf
    s.u_imon = b.u_imon
    s.ready = b.ready != 0.0
    s.acc_x = b.acc_x
    s.acc_y = b.acc_y
    s.acc_z = b.acc_z
    s.gyr_x = b.gyr_x
    s.gyr_y = b.gyr_y
    s.gyr_z = b.gyr_z
    s.u_pot_c2 = b.u_pot_c2
    s.enc_m = b.enc_m
    s.status = b.status


@njit(cache=True, nogil=True)
def run_core(ba, pa, rec, crec, k, n, ca, ea, mda, mpa, moa, sca, pia, tha, vmc, sa, oa, truth, kept):
    """simulate()'s loop from tick k to n: the sample the plant published, the compiled tick, its command held over
    the plant's tick, the trace row and the core's terms (crec: simulate.CORE_COLUMNS). `truth`: sim.true_state, the
    plant's x_h, L, dL/dt, phi to the core. `kept`: Sample records that keep the samples of ticks 1..len(kept) (the
    homing tare's). Returns the next tick: n + 1, or earlier, after the tick that latched a fault (the caller puts
    it in words and calls again)."""
    b = ba[0]
    p = pa[0]
    c = ca[0]
    s = sa[0]
    o = oa[0]
    while k <= n:
        sample_from_plant(s, b)
        if k <= len(kept):
            sample_from_plant(kept[k - 1], b)
        if truth:  # ControlCore.set_truth: the plant's state at the instant of the sample
            core_set_truth(c, b.x_h, b.x_h - b.x_f, b.v_h - b.v_f, b.phi)
        fault = c.fault
        core_tick(c, ea[0], mda[0], mpa[0], moa[0], sca[0], pia[0], tha[0], vmc, s, o, math.nan)
        b.i_set = o.i_cmd
        crec[k, 0] = o.f_des
        crec[k, 1] = o.f_dt
        crec[k, 2] = o.f_err_int
        crec[k, 3] = o.k_v
        crec[k, 4] = o.delta_k
        crec[k, 5] = o.i_ff
        crec[k, 6] = o.i_comp
        crec[k, 7] = o.i_pid
        crec[k, 8] = o.i_limit
        crec[k, 9] = o.stall_count
        crec[k, 10] = o.fault
        crec[k, 11] = o.phase
        tick_rec(b, p)
        record_rec(b, rec, k)
        k += 1
        if c.fault != fault:
            return k
    return k


def simulate_core(m, core: ControlCore, rec: np.ndarray, crec: np.ndarray, n: int, truth: bool, kept=None) -> None:
    """Ticks 1..n of simulate() with the compiled core on machine `m` (rec, crec: n + 1 rows); the core's parts hold
    the run's end state after, and a fault is put in words at the tick that latched it (ControlCore.explain_latched).
    `kept`: a `kept_samples(N)` array that keeps the first N ticks' samples."""
    r = CoreRecords(core)
    kept = _NO_SAMPLES if kept is None else kept
    k = 1
    while k <= n:
        c, e, ma_dt, ma_pid, mon, sched, pid, th = r.recs
        k = run_core(
            m.ba,
            m.pa,
            rec,
            crec,
            k,
            n,
            c,
            e,
            ma_dt,
            ma_pid,
            mon,
            sched,
            pid,
            th,
            core.vmc,
            r.sample,
            r.out,
            truth,
            kept,
        )
        r.sync()  # at a fault or at the end
        if core.fault and not core.fault_reason:
            s = Sample()
            from_record(s, r.sample)
            core.explain_latched(s)


def kept_samples(n: int) -> np.ndarray:
    """Room for n samples (Sample records, by field: kept["u_pot"]), for simulate_core's `kept`."""
    return np.zeros(n, dtype=_SAMPLE_DTYPE)


_NO_SAMPLES = kept_samples(0)
