"""The simulated machine as a Python object: state buffer + parameters, reset, one tick, raw sample, fault injection.

`SimMachine` is what the backends and `simulate` drive. Per tick it costs one compiled call
and a handful of attribute stores; nothing is allocated. Injected values are checked against
`faults.FAULTS`; `restore()` puts a plant whose state went non-finite or out of its physical
bounds back at rest (the clock runs on). The device-side command watchdog (`Watchdog`) lives
here too so the lock-step backend and the wall-clock device share it.
"""

from __future__ import annotations

import math
import struct

import numba
import numpy as np

from hal.types import Sample
from sim_backend.faults import PLANT_FAULTS, check_fault
from sim_backend.physics import kernel
from sim_backend.physics import layout as L
from sim_backend.physics.pack import pack_params, rest_pose
from sim_backend.physics.sensors import seed_state

# Physical bounds of the plant state: outside them (or non-finite) the simulation has diverged.
# (name, low, high); "x_bs_max" as a bound means the screw travel p[P_X_BS_MAX].
STATE_BOUNDS = (
    ("x_h", -1.0, 3.0),
    ("x_f", -1.0, 3.0),
    ("v_h", -50.0, 50.0),
    ("v_f", -50.0, 50.0),
    ("x_bs", -0.1, "x_bs_max"),
    ("v_bs", -50.0, 50.0),
    ("x_c2", -0.1, "x_bs_max"),
    ("v_c2", -50.0, 50.0),
    ("i_act", -100.0, 100.0),
)
_TRAVEL_MARGIN = 0.1  # [m] beyond the screw travel that still counts as physical (contact penetration)
_FLOAT_B = [i for i, n in enumerate(L.B_NAMES) if n not in L.INT_B_FIELDS]
_BOUNDS_IDX = [(L.B_NAMES.index(n), lo, None if hi == "x_bs_max" else hi) for n, lo, hi in STATE_BOUNDS]
_I_ACT = L.B_I_ACT  # unbounded in the study mode (sim.actuator ideal_unlimited: no supply current limit)


def describe_insane(name: str, value: float, x_bs_max: float) -> str:
    """Why `name` = `value` is not a sane plant state: 'x_bs = -5.93881e+12 m outside [-0.1, 0.468] m'."""
    if not -1e300 < value < 1e300:
        return f"{name} = {value!r} (not finite)"
    for n, lo, hi in STATE_BOUNDS:
        if n == name:
            hi = x_bs_max + _TRAVEL_MARGIN if hi == "x_bs_max" else hi
            unit = "A" if name == "i_act" else ("m/s" if name.startswith("v_") else "m")
            return f"{name} = {value:g} {unit} outside [{lo:g}, {hi:g}] {unit}"
    return f"{name} = {value!r}"


def entry_point(dispatcher, *args):
    """The compiled function behind a numba dispatcher for these argument types, without per-call
    type dispatch (saves ~0.7 us a call). Compiles (or loads from the cache) on first use."""
    if not hasattr(dispatcher, "overloads"):  # NUMBA_DISABLE_JIT: a plain Python function
        return dispatcher
    sig = tuple(_typeof(a) for a in args)
    cres = dispatcher.overloads.get(sig)
    return cres.entry_point if cres is not None else dispatcher.compile(sig)


_ARRAY_TYPES: dict = {}


def _typeof(a):
    """numba.typeof, remembered for arrays by what decides their type (the record arrays' structured dtypes take
    0.2 ms each to type: a SimMachine types two)."""
    if not isinstance(a, np.ndarray):
        return numba.typeof(a)
    f = a.flags
    key = (a.dtype, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned)
    t = _ARRAY_TYPES.get(key)
    if t is None:
        t = _ARRAY_TYPES[key] = numba.typeof(a)
    return t


class SimMachine:
    """The test bed in simulation: call `command(i_set, enable)` then `tick()`, read `sample`."""

    __slots__ = (
        "cfg",
        "dt",
        "ba",
        "pa",
        "b",
        "p",
        "mv",
        "sample",
        "seed",
        "_tick",
        "_unpack",
        "_raw",
        "_off",
        "last_restore",
    )

    def __init__(self, cfg, seed: int | None = None, dt: float | None = None):
        self.cfg = cfg
        self.dt = dt if dt is not None else 1.0 / cfg.loop.rate_hz
        self.pa = pack_params(cfg.testbed, cfg.drivetrain, cfg.calibration, cfg.sim, self.dt)
        self.ba = L.new_buffer()
        self.b = L.flat(self.ba)  # flat float64 views of the two records (index with L.B_* / L.P_*)
        self.p = L.flat(self.pa)
        self.mv = L.float_items(self.b)  # item access gives plain Python floats, cheaply
        self.sample = Sample()
        self._unpack = struct.Struct(L.SAMPLE_BLOCK_FORMAT).unpack_from
        self._raw = self.b.data.cast("B")  # self.b.data: memoryview(self.b)
        self._off = L.SAMPLE_BLOCK_START * 8
        self.seed = cfg.sim.seed if seed is None else seed
        self._tick = entry_point(kernel.tick, self.ba, self.pa)
        self.last_restore = (-1, 0.0)
        self.reset()

    # ------------------------------------------------------------------ set-up
    def reset(
        self,
        seed: int | None = None,
        *,
        x_h: float | None = None,
        x_f: float | None = None,
        v_h: float = 0.0,
        v_f: float = 0.0,
        x_bs: float = 0.0,
    ) -> None:
        """Back to t = 0 at rest (the static equilibrium) or at the pose given; new seed if given.

        The drive train is reset with the leg: the cable's rest angle psi0 is set from the state at
        reset (pose and carriage), so the cable starts just taut there, never pre-stretched, and slack by
        sim.cable_slack (0: none).
        """
        if seed is not None:
            self.seed = seed
        b = self.b
        b[:] = 0.0
        x_h0, x_f0 = rest_pose(self.pa)
        b[L.B_X_H] = x_h0 if x_h is None else x_h
        b[L.B_X_F] = x_f0 if x_f is None else x_f
        b[L.B_V_H] = v_h
        b[L.B_V_F] = v_f
        b[L.B_X_BS] = b[L.B_X_C2] = x_bs
        kernel.take_up_cable(self.ba, self.pa)
        b[L.B_RNG_HI], b[L.B_RNG_LO] = seed_state(self.seed)
        kernel.settle(self.ba, self.pa)
        self._fill()

    # ------------------------------------------------------------------ per tick
    def command(self, i_set: float, enable: bool) -> None:
        mv = self.mv
        mv[L.B_I_SET] = i_set
        mv[L.B_ENABLE] = 1.0 if enable else 0.0

    def tick(self) -> Sample:
        """Advance one control tick under the held command; returns the (overwritten) sample."""
        self._tick(self.ba, self.pa)
        self._fill()
        return self.sample

    def refresh_sample(self) -> None:
        """`sample` from the state record, after compiled code stepped the machine."""
        self._fill()

    def _fill(self) -> None:
        # one C-level unpack of the published block (layout.SAMPLE_BLOCK, Sample slot order; the
        # integer fields are int64 in the record): ~0.7 us instead of ~2.7 us of item reads and int()s
        s = self.sample
        (
            s.seq,
            s.t_dev,
            s.u_pot,
            s.u_lc_dt,
            s.u_lc_grf,
            s.u_imon,
            ready,
            s.acc_x,
            s.acc_y,
            s.acc_z,
            s.gyr_x,
            s.gyr_y,
            s.gyr_z,
            s.u_pot_c2,
            s.enc_m,
            s.status,
        ) = self._unpack(self._raw, self._off)
        s.ready = ready != 0.0

    # ------------------------------------------------------------------ faults and truth
    def inject(self, name: str, value) -> None:
        """Runtime fault injection into the plant: ripple [A], sag [fraction], drive_fault, spike_storm,
        ground_height [m]; the value is checked against faults.FAULTS (ValueError naming the range)."""
        x = check_fault(name, value, PLANT_FAULTS)
        p = self.p
        if name == "ripple":
            p[L.P_RIPPLE_A] = x
        elif name == "sag":
            p[L.P_SAG] = x
        elif name == "drive_fault":
            p[L.P_FAULT] = 1.0 if x else 0.0
        elif name == "spike_storm":
            p[L.P_SPIKE_STORM] = 1.0 if x else 0.0
        else:  # ground_height
            p[L.P_H_G] = x

    def first_insane(self) -> int:
        """Buffer index (L.B_*) of the first state value that is non-finite or outside STATE_BOUNDS; -1 if sane."""
        b = self.b
        for i in _FLOAT_B:
            if not -1e300 < b[i] < 1e300:
                return i
        x_bs_max = self.p[L.P_X_BS_MAX] + _TRAVEL_MARGIN
        study = self.p[L.P_I_SUP_MAX] == math.inf
        for i, lo, hi in _BOUNDS_IDX:
            if not lo <= b[i] <= (x_bs_max if hi is None else hi) and not (study and i == _I_ACT):
                return i
        return -1

    def insanity(self) -> str:
        """'' if the plant's state is finite and within its physical bounds, else what is not."""
        k = self.first_insane()
        return "" if k < 0 else describe_insane(L.B_NAMES[k], float(self.b[k]), self.p[L.P_X_BS_MAX])

    def restore(self, force: bool = False) -> str:
        """Re-initialise a plant that went non-finite or out of its physical bounds (or any plant, with
        `force`): parameters as configured (injected plant faults cleared), state at rest.

        The device clock, the sample sequence, the noise generator and the held command run on, so
        the control side sees a continuous device (no time or sequence jump). Returns the reason it
        restored ('' = the plant was sane and is left alone); `last_restore` keeps (buffer index, value)
        of what was wrong ((-1, 0.0) if nothing was) for a device that reports it as numbers."""
        k = self.first_insane()
        self.last_restore = (k, float(self.b[k]) if k >= 0 else 0.0)
        why = describe_insane(L.B_NAMES[k], self.last_restore[1], self.p[L.P_X_BS_MAX]) if k >= 0 else ""
        if not why and not force:
            return ""
        b, p, rec = self.b, self.p, self.ba[0]
        seq, t, rng_hi, rng_lo = int(rec["seq"]), b[L.B_T], b[L.B_RNG_HI], b[L.B_RNG_LO]
        i_set, enable = b[L.B_I_SET], b[L.B_ENABLE]
        p[:] = L.flat(pack_params(self.cfg.testbed, self.cfg.drivetrain, self.cfg.calibration, self.cfg.sim, self.dt))
        self.reset()
        rec["seq"] = seq
        b[L.B_T], b[L.B_RNG_HI], b[L.B_RNG_LO] = t, rng_hi, rng_lo
        b[L.B_I_SET], b[L.B_ENABLE] = i_set, enable
        kernel.settle(self.ba, self.pa)
        self._fill()
        return why or "forced"

    def truth(self) -> dict:
        """The real machine's state (not what the sensors say)."""
        return {name: float(self.ba[0][name]) for name in L.TRUE_FIELDS}

    def energy(self) -> float:
        """Mechanical energy of the plant now [J] (physics.energy)."""
        return float(kernel.energy_of(self.ba, self.pa))


class Watchdog:
    """Device-side command watchdog: Command.seq not advancing for `timeout` -> drive disabled.

    It stays tripped (enable forced false) until a command with a new seq and enable=True
    arrives. `update` returns the enable the drive actually sees.
    """

    __slots__ = ("timeout", "last_seq", "t_last", "tripped")

    def __init__(self, timeout: float):
        self.timeout = timeout
        self.last_seq: int | None = None
        self.t_last = 0.0
        self.tripped = False

    def update(self, seq: int, enable: bool, t: float) -> bool:
        if seq != self.last_seq:
            self.last_seq = seq
            self.t_last = t
            if self.tripped and enable:
                self.tripped = False
        elif t - self.t_last > self.timeout:
            self.tripped = True
        return enable and not self.tripped
