"""ControlCore.tick regression: every TickOutput field, tick by tick, bit-identical to main's tick and to the unfused reference.

Four checks of the fused (fast) tick:
1. against `tests/data/control_tick_main.npz`, recorded with the tick of main at d3e6f0a
   (before the tick was fused for speed): raw samples of the benchmark's synthetic hop, the
   configurations and every output field of five scenarios (modes, schedules, PID, faults,
   clearing, a parameter change, repeated samples);
2. the same recording against `reference_tick` below — a verbatim copy of that tick, built
   from the pure helper objects (`LegEstimator.update`, `MovingAverage.push`,
   `SafetyMonitor.check_*`, `Schedule.step`, `ForcePid.step`, `ThermalBudget.step`) — so the
   reference itself is pinned;
3. fused against reference on arbitrary inputs and lifecycle calls (hypothesis), comparing
   outputs and the helper objects' whole state after every tick;
4. the estimator's spike paths: unsaturated spikes stay on the fused path (LegEstimator.update
   is never called) and saturated readings, which the fused tick hands to update(), match.

Floats are compared by their bit patterns (so -0.0 != 0.0 and NaN == NaN of the same payload).
Regenerate the fixture only from a known-good tick: `python tests/test_control_tick_regression.py`.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from control.controller import PUSH
from control.core import ControlCore, TickOutput
from control.safety import FAULT_COMMAND, FAULT_ESTIMATE, FAULT_NONE, FAULT_STALL_LIMIT
from hal.types import Sample
from hopperd import config as C

FIXTURE = Path(__file__).parent / "data" / "control_tick_main.npz"
DT = 1e-3
REST = 250  # ticks at rest before the tare (the tare averages the last 200)
HOP = 720  # hopping ticks: just over one 0.71 s hop period

SAMPLE_FLOATS = ("t_dev", "u_pot", "u_lc_dt", "u_lc_grf", "u_imon", "u_pot_c2")
SAMPLE_INTS = ("seq", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "enc_m", "status", "code")

# name -> (config changes, events by hop tick index). Events run before that tick's sample:
# ("repeat", n) ticks the previous sample n more times (same seq: nothing new), ("bad", field,
# value) ticks a corrupted copy instead, ("set", changes) calls set_controller, ("stop",),
# ("start",), ("clear",) the lifecycle calls.
SCENARIOS = {
    "vmc": ({}, {
        100: [("repeat", 2)],
        400: [("bad", "u_pot", math.nan)],
        420: [("clear",), ("start",)],
        500: [("set", {"controller.delta_w": 3.0, "controller.i_max": 8.0})],
        600: [("bad", "seq", 10_000)],
        610: [("clear",), ("start",)],
    }),
    "vmc_pid_kalveram": ({"controller.pid.enabled": True, "controller.schedule": "kalveram"}, {
        300: [("stop",)],
        330: [("start",)],
        450: [("repeat", 3)],
    }),
    "pid_force": ({"controller.mode": "pid_force", "controller.schedule": "bang_bang"}, {
        200: [("bad", "u_lc_dt", math.inf)],
        210: [("clear",), ("start",)],
    }),
    # the bench's cable carriage reads slightly below 0 V at rest: widen the SEA pot's ADC range
    "sea_position": ({"drivetrain.layout": "series_elastic", "controller.mode": "sea_position",
                      "calibration.pot_c2.u_min": -1.0}, {
        500: [("bad", "u_pot_c2", 9.0)],
        520: [("clear",), ("start",)],
    }),
    # a 0.1 s timeout and a FALL that ends at once: PUSH stalls twice in 0.2 s, the second one faults
    "stall": ({"controller.schedule": "bang_bang", "controller.pid.enabled": True, "controller.stall_limit": 2,
               "controller.stall_timeout": 0.1, "controller.stall_rest": 0.0, "controller.x_h_minus": 0.44}, {
        450: [("clear",), ("start",), ("set", {"controller.schedule": "continuous"})],
        600: [("set", {"controller.schedule": "constant", "controller.k_const": 80.0})],
    }),
}


# --------------------------------------------------------------------------- the reference: main's tick, verbatim
def reference_tick(self: ControlCore, s) -> TickOutput:
    """ControlCore.tick as it was on main (d3e6f0a), over the helper objects' methods."""
    if self._pending is not None:
        ctl, self._pending = self._pending, None
        self._configure(ctl)
    o = self.out
    dt = self.dt
    seq = s.seq
    new = seq != self.seq_prev and seq >= 0
    self.seq_prev = seq
    o.seq = seq
    o.t_dev = s.t_dev
    active = self.active

    mon = self.monitor
    code = mon.check_sample(s, active)

    x_f = (s.u_pot - self.pot_zero) * self.pot_mpv - self.x_f_off
    o.x_f = x_f
    x_bs = s.enc_m * self.m_per_count - self.x_bs_off
    o.x_bs = x_bs
    if new:
        xp = self.x_bs_prev
        if xp == xp:
            o.v_bs += self.alpha_v * ((x_bs - xp) / dt - o.v_bs)
        self.x_bs_prev = x_bs
    if self.sea:
        x_c2 = (s.u_pot_c2 - self.c2_zero) * self.c2_mpv - self.x_c2_off
        o.x_c2 = x_c2
        o.f_dt = self.k_sea * (x_bs - x_c2 - self.l_sea0)
    else:
        f_raw = self.lc_gain * s.u_lc_dt - self.lc_pre - self.f_dt_off
        o.f_dt = self.ma_dt.push(f_raw) if new else self.ma_dt.mean
        if not (-1e300 < f_raw < 1e300):
            o.f_dt = f_raw
    o.f_grf = self.grf_gain * s.u_lc_grf - self.f_grf_off
    o.i_meas = i_meas = (s.u_imon - self.im_off) * self.im_apv

    est = self.est
    if new:
        est.update(s.acc_x, s.acc_y, s.acc_z, s.gyr_z, x_f)
    o.psi = est.psi
    o.psi_dot = est.psi_dot
    o.phi = est.phi
    o.x_h = x_h = est.x_h
    o.l = length = est.l
    o.l_dot = est.l_dot
    o.v_f = est.v_f
    o.on_ground = est.on_ground
    o.at_knee_stop = est.at_knee_stop
    o.est_valid = valid = est.valid
    o.imu_spike = est.spike

    if code == FAULT_NONE:
        code = mon.check_state(o)
        if code == FAULT_NONE and active and not valid:
            code = FAULT_ESTIMATE
            mon.reason = "no valid thigh-angle estimate while running"
    if code:
        self._latch(code, mon.reason)
        active = False

    sched = self.schedule
    if active:
        lim = self.thermal.limit
        phase = sched.step(x_h, length, est.l_dot, dt)
        k_v = sched.k_v
        tau = self.two_l1 * math.cos(0.5 * o.phi) * (
            (k_v * (self.l0 - length) - self.m_g) * self.m_u_over_m + self.w_g)
        f_des = tau * self.inv_rp_eta
        f_dt = o.f_dt
        i_ff = 0.0
        i_pid = 0.0
        if self.sea_mode:
            err = self.l_sea0 + f_des / self.k_sea - (x_bs - o.x_c2)
            i_pid = self.sea_kp * err - self.sea_kd * o.v_bs
        else:
            if self.ff_on:
                i_ff = f_des * self.a_per_n
            if self.pid_on:
                if phase == PUSH:
                    i_pid = self.pid.step(f_des - f_dt, dt)
                else:
                    self.pid.reset()
        if phase == PUSH:
            e = f_des - f_dt
            o.f_err_int += (e if e >= 0.0 else -e) * dt
        i_comp = sched.i_comp
        i = i_ff + i_comp + i_pid
        if i > lim:
            i = lim
        elif i < -lim:
            i = -lim
        elif not (-1e300 < i < 1e300):
            self._latch(FAULT_COMMAND, f"i = {i!r} (i_ff {i_ff!r}, i_comp {i_comp!r}, i_pid {i_pid!r})")
            i = 0.0
        o.phase = phase
        o.k_v = k_v
        o.delta_k = sched.delta_k
        o.tau = tau
        o.f_des = f_des
        o.i_ff = i_ff
        o.i_comp = i_comp
        o.i_pid = i_pid
        o.stall_count = sched.stall_count
        if sched.stalled and self.stall_limit and sched.stall_count >= self.stall_limit:
            self._latch(FAULT_STALL_LIMIT, f"{sched.stall_count} stalls (limit {self.stall_limit})")
            i = 0.0
    else:
        lim = self.thermal.limit
        i = 0.0
        o.k_v = o.delta_k = o.tau = o.f_des = o.i_ff = o.i_comp = o.i_pid = 0.0
    o.i_cmd = i
    o.t_phase = sched.t_phase
    o.active = self.active

    i2 = i * i
    im2 = i_meas * i_meas
    if im2 > i2 and im2 < 1e300:
        i2 = im2
    th = self.thermal
    th.step(i2, dt)
    o.i_limit = lim
    o.i2t = th.fraction
    o.fault = self.fault
    o.fault_reason = self.fault_reason
    return o


# --------------------------------------------------------------------------- scenarios
def make_core(cfg) -> ControlCore:
    return ControlCore(cfg.testbed, cfg.drivetrain, cfg.calibration, cfg.estimator, cfg.controller, cfg.safety, DT)


def samples_from_arrays(arrays: dict) -> list[Sample]:
    n = len(arrays["seq"])
    out = []
    for k in range(n):
        s = Sample()
        for f in SAMPLE_FLOATS:
            setattr(s, f, float(arrays[f][k]))
        for f in SAMPLE_INTS:
            setattr(s, f, int(arrays[f][k]))
        s.ready = bool(arrays["ready"][k])
        out.append(s)
    return out


def run_scenario(cfg, samples: list[Sample], events: dict, tick) -> dict[str, list]:
    """Drive a core through REST ticks, a tare, start and the hop with its events; every TickOutput field per tick."""
    core = make_core(cfg)
    rows: dict[str, list] = {name: [] for name in TickOutput.FIELDS}

    def step(s):
        o = tick(core, s)
        for name in TickOutput.FIELDS:
            rows[name].append(getattr(o, name))

    for s in samples[:REST]:
        step(s)
    core.tare(samples[REST - 200:REST])
    core.start()
    prev = samples[REST - 1]
    for k, s in enumerate(samples[REST:]):
        for ev in events.get(k, ()):
            kind = ev[0]
            if kind == "repeat":
                for _ in range(ev[1]):
                    step(prev)
            elif kind == "bad":
                s = _copy(s)
                setattr(s, ev[1], ev[2])
            elif kind == "set":
                core.set_controller(C.replace(cfg, ev[1]).controller)
            elif kind == "stop":
                core.stop()
            elif kind == "start":
                core.start()
            elif kind == "clear":
                core.clear_fault()
        step(s)
        prev = s
    return rows


def _copy(s: Sample) -> Sample:
    t = Sample()
    t.copy_from(s)
    return t


def scenario_config(stored: dict, changes: dict):
    """The recorded configuration (merged onto today's defaults, so added keys keep loading), then the changes."""
    base = C.from_dict(C.merge(C.to_dict(C.load()), stored), "fixture")
    return C.replace(base, changes) if changes else base


def to_array(name: str, values: list) -> np.ndarray:
    if name == "fault_reason":
        return np.array(values, dtype=np.str_)
    if isinstance(values[0], bool):
        return np.array(values, dtype=np.bool_)
    if isinstance(values[0], int):
        return np.array(values, dtype=np.int64)
    return np.array(values, dtype=np.float64)


def assert_same(name: str, got: np.ndarray, want: np.ndarray, scenario: str) -> None:
    assert got.shape == want.shape, f"{scenario}.{name}: {got.shape} ticks vs {want.shape}"
    if want.dtype == np.float64:
        assert got.dtype == np.float64, f"{scenario}.{name}: dtype {got.dtype}"
        diff = np.flatnonzero(got.view(np.int64) != want.view(np.int64))
    else:
        diff = np.flatnonzero(got != want)
    if diff.size:
        k = diff[0]
        pytest.fail(f"{scenario}.{name}: {diff.size} ticks differ, first at tick {k}: got {got[k]!r}, main {want[k]!r}")


@functools.lru_cache(maxsize=1)
def recording():
    """(stored config, samples, arrays) of the fixture, read once."""
    with np.load(FIXTURE) as z:
        data = {key: z[key] for key in z.files}
    stored = json.loads(str(data["config_json"]))
    samples = samples_from_arrays({k[len("sample__"):]: v for k, v in data.items() if k.startswith("sample__")})
    return stored, samples, data


@pytest.fixture(scope="module")
def recorded():
    return recording()


TICKS = {"fused": lambda core, s: core.tick(s), "reference": reference_tick}


@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("which", list(TICKS))
def test_tick_matches_main_bit_for_bit(recorded, scenario, which):
    stored, samples, data = recorded
    changes, events = SCENARIOS[scenario]
    rows = run_scenario(scenario_config(stored, changes), samples, events, TICKS[which])
    for name in TickOutput.FIELDS:
        assert_same(name, to_array(name, rows[name]), data[f"{scenario}__{name}"], scenario)


def test_fixture_exercises_what_it_claims(recorded):
    """The recording is not trivially constant: it runs, switches phase, faults and recovers."""
    _, samples, data = recorded
    assert len(samples) == REST + HOP
    for scenario in SCENARIOS:
        active = data[f"{scenario}__active"]
        assert active.any() and not active.all()
        assert len(set(data[f"{scenario}__phase"][active].tolist())) == 2
        assert np.isfinite(data[f"{scenario}__i_cmd"]).all()
    assert set(data["vmc__fault"].tolist()) >= {0, 1, 3}  # NaN, then the sequence gap
    assert (data["stall__fault"] == FAULT_STALL_LIMIT).any() and data["stall__stall_count"].max() == 2
    assert (data["vmc_pid_kalveram__i_pid"] != 0.0).any() and (data["sea_position__x_c2"] != 0.0).any()


# --------------------------------------------------------------------------- fused vs reference on any input
HELPERS = ("est", "ma_dt", "monitor", "schedule", "pid", "thermal")


def state_of(core: ControlCore) -> dict:
    """Every slot of the core's run state and of its helper objects (floats by bit pattern)."""
    def key(v):
        return ("f", float(v).hex()) if isinstance(v, float) else v

    out = {name: key(getattr(core, name)) for name in ("active", "fault", "fault_reason", "seq_prev", "x_bs_prev")}
    for part in HELPERS:
        obj = getattr(core, part)
        for slot in type(obj).__slots__:
            v = getattr(obj, slot)
            out[f"{part}.{slot}"] = [key(x) for x in v] if isinstance(v, list) else key(v)
    for name in TickOutput.FIELDS:
        out[f"out.{name}"] = key(getattr(core.out, name))
    return out


weird_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10, 10),
    st.sampled_from([0.0, -0.0, 5.0, -4.0, 1e300, -1e300, 1e308, math.nan, math.inf, -math.inf]),
)
weird_int = st.one_of(st.integers(-40000, 40000), st.integers(-(2**40), 2**40),
                      st.sampled_from([32767, -32768, 2**30, -(2**30), 0]))
imu_count = st.one_of(st.integers(-32768, 32767), st.sampled_from([32767, -32768, 32766, -32767, 0]))
CORRUPTIBLE = ("u_pot", "u_lc_dt", "u_lc_grf", "u_imon", "u_pot_c2", "acc_x", "acc_y", "acc_z", "gyr_z", "enc_m",
               "t_dev")
# one tick: a recorded hop sample (`pick`) continuing our seq and t_dev, maybe one field replaced,
# maybe IMU counts from anywhere in int16 (gyro jumps, accelerometer spikes, saturation)
tick_row = st.tuples(
    st.sampled_from(["tick"] * 6 + ["same", "start", "stop", "clear", "set"]),
    st.floats(0.0, 1.0),
    st.one_of(st.none(), st.none(), st.tuples(st.sampled_from(CORRUPTIBLE), st.one_of(weird_float, weird_int)),
              st.tuples(st.just("status"), st.sampled_from([1, 8]))),
    st.one_of(st.none(), st.tuples(imu_count, imu_count, imu_count, imu_count)),
    st.one_of(st.just(1), st.just(1), st.integers(-2, 12)),
)
# extra configuration for the differential test: at 2 g / 250 dps full scale a saturated reading is
# below the spike thresholds (4 g, 4 rad/s per tick), so only the saturation tests flag it
DIFF_CONFIGS = {name: changes for name, (changes, _) in SCENARIOS.items()}
DIFF_CONFIGS["imu_2g_250dps"] = {"calibration.imu.accel_range_g": 2, "calibration.imu.gyro_range_dps": 250}

_CFG_CACHE: dict = {}


def warm_pair(recorded, name):
    stored, samples, _ = recorded
    if name not in _CFG_CACHE:
        cfg = scenario_config(stored, DIFF_CONFIGS[name])
        _CFG_CACHE[name] = (cfg, C.replace(cfg, {"controller.delta_w": 2.0, "controller.i_max": 6.0}).controller)
    cfg, other = _CFG_CACHE[name]
    fused, ref = make_core(cfg), make_core(cfg)
    for s in samples[:REST]:  # a warm, tared, running start from the recorded rest
        fused.tick(s)
        reference_tick(ref, s)
    for c in (fused, ref):
        c.tare(samples[REST - 200:REST])
        c.start()
    return fused, ref, other, samples


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(config=st.sampled_from(list(DIFF_CONFIGS)), rows=st.lists(tick_row, min_size=1, max_size=30))
def test_fused_tick_equals_reference_on_any_input(config, rows):
    fused, ref, other, samples = warm_pair(recording(), config)
    s = _copy(samples[REST])
    for op, pick, corrupt, imu, seq_step in rows:
        if op in ("start", "stop", "clear", "set"):
            for c in (fused, ref):
                if op == "start":
                    c.start()
                elif op == "stop":
                    c.stop()
                elif op == "clear":
                    c.clear_fault()
                else:
                    c.set_controller(other)
            continue
        if op == "tick":
            good = samples[REST + int(pick * (HOP - 1))]
            for k in ("u_pot", "u_lc_dt", "u_lc_grf", "u_imon", "u_pot_c2", "acc_x", "acc_y", "acc_z", "gyr_z",
                      "enc_m"):
                setattr(s, k, getattr(good, k))
            s.status = 0
            s.seq += seq_step
            s.t_dev = s.t_dev + DT * max(seq_step, 1) if math.isfinite(s.t_dev) else 0.0
            if imu is not None:
                s.acc_x, s.acc_y, s.acc_z, s.gyr_z = imu
            if corrupt is not None:
                setattr(s, *corrupt)
        fused.tick(s)
        reference_tick(ref, s)
        assert state_of(fused) == state_of(ref)


def _imu_rows(samples, rows):
    s = _copy(samples[REST])
    out = []
    for acc_x, acc_y, gyr_z in rows:
        s.seq += 1
        s.t_dev += DT
        s.acc_x, s.acc_y, s.gyr_z = acc_x, acc_y, gyr_z
        out.append(_copy(s))
    return out


def test_unsaturated_spikes_stay_on_the_fused_path_and_match(recorded):
    """Default 16 g / 2000 dps: 5 g accelerometer spikes and 5 rad/s gyro jumps (five in a row, beyond spike_max)
    are handled by the fused estimator — LegEstimator.update is never called — exactly like the reference."""
    from unittest import mock

    from control.estimator import LegEstimator

    fused, ref, _, samples = warm_pair(recorded, "vmc")
    assert fused.cal.imu.accel_range_g == 16 and fused.cal.imu.gyro_range_dps == 2000
    rows = _imu_rows(samples, [(10240 if k % 7 == 3 else 2000, 600, 4700 if (k % 5 == 1 or 30 <= k <= 34) else 10)
                               for k in range(60)])
    spikes0 = fused.est.spikes
    states, rejects = [], []
    with mock.patch.object(LegEstimator, "update", side_effect=AssertionError("fell back to update")):
        for r in rows:
            fused.tick(r)
            states.append(state_of(fused))
            rejects.append(fused.est.rejects)
    assert fused.est.spikes - spikes0 >= 15
    assert max(rejects) == fused.est.spike_max and rejects[34] == 0  # the fourth jump in a row is accepted
    for r, want in zip(rows, states):
        reference_tick(ref, r)
        assert state_of(ref) == want


def test_saturated_imu_readings_match_the_reference(recorded):
    """2 g / 250 dps: a saturated accelerometer (2 g) or gyro (4.4 rad/s, reached by small steps) is a spike
    only through the saturation tests; the fused tick leaves those samples to LegEstimator.update."""
    fused, ref, _, samples = warm_pair(recorded, "imu_2g_250dps")
    ramp = [(16000, 3000, 10 + 2500 * k) for k in range(13)]  # 0.33 rad/s per tick up to 30010
    rows = _imu_rows(samples, [(16000, 3000, 10)] * 30 + [(32767, 3000, 10), (16000, -32768, 10)]
                     + [(16000, 3000, 10)] * 25 + ramp + [(16000, 3000, 32767)] * 2 + [(16000, 3000, 30000)] * 5)
    spikes = []
    for r in rows:
        fused.tick(r)
        reference_tick(ref, r)
        assert state_of(fused) == state_of(ref)
        spikes.append(fused.est.spike)
    assert spikes[30] and spikes[31] and spikes[30 + 2 + 25 + 13] and not spikes[29]


# --------------------------------------------------------------------------- regenerating the recording
def write_fixture(path: Path = FIXTURE) -> None:
    """Record the scenarios with the tick in this tree (run only on a known-good tick)."""
    from hopperd.bench import control_core as B

    cfg = C.load()
    stored = {k: v for k, v in C.to_dict(cfg).items()
              if k in ("testbed", "drivetrain", "calibration", "estimator", "controller", "safety")}
    samples = B.synth_samples(cfg, HOP, DT, seed=7, rest=REST)
    arrays: dict[str, np.ndarray] = {"config_json": np.array(json.dumps(stored, sort_keys=True))}
    for f in SAMPLE_FLOATS:
        arrays[f"sample__{f}"] = np.array([getattr(s, f) for s in samples], dtype=np.float64)
    for f in SAMPLE_INTS:
        arrays[f"sample__{f}"] = np.array([getattr(s, f) for s in samples], dtype=np.int64)
    arrays["sample__ready"] = np.array([s.ready for s in samples], dtype=np.bool_)
    samples = samples_from_arrays({k[len("sample__"):]: v for k, v in arrays.items() if k.startswith("sample__")})
    for name, (changes, events) in SCENARIOS.items():
        rows = run_scenario(scenario_config(stored, changes), samples, events, lambda core, s: core.tick(s))
        for field in TickOutput.FIELDS:
            arrays[f"{name}__{field}"] = to_array(field, rows[field])
    path.parent.mkdir(exist_ok=True)
    np.savez_compressed(path, **arrays)
    print(f"wrote {path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    write_fixture()
