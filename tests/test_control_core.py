"""ControlCore end to end: rest figures, lifecycle, parameter changes between ticks, every fault injected, latching,
tare, modes, property test over any input."""

from __future__ import annotations

import math
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from control import calibration as K
from control import laws
from control import row as R
from control.controller import FALL, PUSH
from control.core import ControlCore, TickOutput, validate_controller
from control.estimator import encode_accel, encode_gyro
from hal.types import STATUS_LINK_LOST, Sample
from hopperd import config as C

pytestmark = pytest.mark.unit

DT = 1e-3
G = 9.81


def core_for(cfg):
    return ControlCore(cfg.testbed, cfg.drivetrain, cfg.calibration, cfg.estimator, cfg.controller, cfg.safety, DT)


class Feeder:
    """Makes raw samples of a given physical state through the inverse calibrations (what a sensor model does)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.seq = 0
        self.s = Sample()

    def sample(self, *, x_f=0.0, length=0.2, f_dt=0.0, f_grf=0.0, i=0.0, psi_dot=0.0, acc=1.0, x_bs=0.0, x_c2=0.0):
        c = self.cfg.calibration
        s = self.s
        s.seq = self.seq
        s.t_dev = self.seq * DT
        self.seq += 1
        s.u_pot = K.pot_volts(x_f, c.pot)
        s.u_lc_dt = K.f_dt_volts(f_dt, c.load_cell_dt, G)
        s.u_lc_grf = K.f_grf_volts(f_grf, c.load_cell_grf, G)
        s.u_imon = K.current_volts(i, c.current_monitor)
        psi = laws.psi_from_length(length, self.cfg.testbed.l1)  # inverse of (3.3)
        s.acc_x = encode_accel(acc * math.cos(psi), c.imu)
        s.acc_y = encode_accel(acc * math.sin(psi), c.imu)
        s.acc_z = 0
        s.gyr_z = encode_gyro(psi_dot, c.imu)
        s.enc_m = round(x_bs / K.m_per_count(c.encoder, self.cfg.drivetrain))
        s.u_pot_c2 = K.pot_volts(x_c2, c.pot_c2)
        s.status = 0
        return s


def pose(core, length):
    """Put the estimator at a leg length at once (the Feeder's poses jump; a real leg's gyro would follow)."""
    core.est.set_attitude(laws.psi_from_length(length, core.tb.l1))


def settle(core, feed, n=30, **state):
    for _ in range(n):
        o = core.tick(feed.sample(**state))
    return o


def test_rest_figures_through_the_pipeline(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    o = settle(core, feed)
    assert o.est_valid and not o.active and o.i_cmd == 0.0
    assert o.x_h == pytest.approx(0.2, abs=1e-4) and o.x_f == pytest.approx(0.0, abs=1e-12)
    core.start()
    o = core.tick(feed.sample())
    assert o.active and o.phase == PUSH
    assert o.k_v == pytest.approx(65.4)
    assert o.tau == pytest.approx(11.98, abs=0.01)
    assert o.f_des == pytest.approx(391.5, abs=0.6)
    assert o.i_ff == pytest.approx(10.36, abs=0.02)
    assert o.i_comp == 1.0
    assert o.i_cmd == 10.5  # sits at the current limit
    assert isinstance(o, TickOutput) and o is core.out  # one preallocated record


def test_stop_zeroes_the_command_next_tick_and_estimation_continues(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed)
    core.start()
    assert core.tick(feed.sample()).i_cmd != 0.0
    core.stop()
    o = core.tick(feed.sample())
    assert not o.active and o.i_cmd == 0.0 and o.i_ff == 0.0
    psi0 = o.psi
    o = settle(core, feed, 100, psi_dot=1.0)
    assert o.psi_dot == pytest.approx(1.0, abs=0.01) and o.psi - psi0 > 0.05  # still estimating


def test_pid_runs_in_push_and_is_reset_in_fall(cfg):
    c2 = C.replace(cfg, {"controller.pid.enabled": True})
    core, feed = core_for(c2), Feeder(c2)
    f_dt = 380.0  # F_des at rest is 391.6 N: 11.6 N short keeps the PID below its clamp
    settle(core, feed, f_dt=f_dt)
    core.start()
    for _ in range(50):
        o = core.tick(feed.sample(f_dt=f_dt))
    assert o.phase == PUSH and 0.0 < o.i_pid < 3.0 and core.pid.integ > 0.0
    pose(core, 0.42)
    o = core.tick(feed.sample(x_f=0.05, length=0.42, f_dt=100.0))  # x_h = 0.47 >= x_h+
    assert o.phase == FALL and o.i_pid == 0.0
    assert core.pid.integ == 0.0 and core.pid.i_out == 0.0
    assert o.k_v == 0.0 and o.i_comp == -2.5


@pytest.mark.parametrize("in_fall", ["run", "hold"])
def test_the_pid_in_fall_either_runs_on_or_holds_its_states_with_its_output_off(cfg, in_fall):
    """controller.pid.in_fall: run = a Simulink PID whose output is multiplied by c_switch (its integrator takes
    the FALL's error too), hold = one inside an enabled subsystem (states held while disabled, resumed at PUSH)."""
    c2 = C.replace(
        cfg, {"controller.pid.enabled": True, "controller.pid.in_fall": in_fall, "controller.pid.anti_windup": False}
    )
    core, feed = core_for(c2), Feeder(c2)
    settle(core, feed, f_dt=380.0)
    core.start()
    for _ in range(50):
        core.tick(feed.sample(f_dt=380.0))
    held = core.pid.integ
    assert held > 0.0
    pose(core, 0.42)
    errs = []
    for _ in range(20):  # the core reuses its TickOutput: read each tick's values as it comes
        o = core.tick(feed.sample(x_f=0.05, length=0.42, f_dt=100.0))
        assert o.phase == FALL and o.i_pid == 0.0 and o.i_cmd == o.i_comp + o.i_ff
        errs.append(o.f_des - o.f_dt)
    if in_fall == "hold":
        assert core.pid.integ == held
    else:  # the FALL's F_des - F_dt (the PID's feedback: the recorded F_dt) winds it down
        assert max(errs) < 0.0 and core.pid.integ == pytest.approx(held + sum(errs) * DT, rel=1e-9)
    carried = core.pid.integ
    pose(core, 0.21)
    o = core.tick(feed.sample(length=0.21, f_dt=100.0))  # x_h <= x_h-: PUSH again, the PID resumes
    assert o.phase == PUSH and core.pid.integ == pytest.approx(carried + (o.f_des - o.f_dt) * DT, rel=1e-9)
    # a fault zeroes it in either mode: no current, no state carried into the next start
    bad = feed.sample(length=0.21, f_dt=100.0)
    bad.u_pot = math.nan
    o = core.tick(bad)
    assert o.fault and o.i_cmd == 0.0 and o.i_pid == 0.0 and core.pid.integ == 0.0


def test_an_unknown_in_fall_mode_is_refused_by_name(cfg):
    with pytest.raises(C.ConfigError, match="in_fall"):
        C.replace(cfg, {"controller.pid.in_fall": "freeze"})


def test_f_err_int_accumulates_in_push_and_restarts_with_a_run(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed, f_dt=50.0)
    core.start()
    total = 0.0
    for _ in range(100):
        o = core.tick(feed.sample(f_dt=50.0))
        total += abs(o.f_des - o.f_dt) * DT
    assert o.f_err_int == pytest.approx(total)
    pose(core, 0.42)
    o = core.tick(feed.sample(x_f=0.05, length=0.42, f_dt=50.0))  # FALL: c_switch = 0
    assert o.phase == FALL
    assert core.tick(feed.sample(x_f=0.05, length=0.42, f_dt=50.0)).f_err_int == pytest.approx(o.f_err_int)
    core.start()
    assert core.out.f_err_int == 0.0


def test_set_controller_applies_at_the_next_tick_only_if_valid(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed)
    core.start()
    core.tick(feed.sample())
    new = C.replace(cfg, {"controller.i_max": 4.0, "controller.thermal.i_cont": 3.0}).controller
    core.set_controller(new)
    assert core.out.i_cmd == 10.5  # nothing changes between ticks
    assert core.tick(feed.sample()).i_cmd == 4.0
    with pytest.raises(ValueError, match="x_h_minus"):
        core.set_controller(msgspec_replace(new, x_h_minus=0.5))
    with pytest.raises(ValueError):
        core.set_controller(msgspec_replace(new, i_max=-1.0))  # range-checked even if built by hand
    with pytest.raises(ValueError, match="series_elastic"):
        core.set_controller(msgspec_replace(new, mode="sea_position"))
    with pytest.raises(ValueError):
        core.set_controller({"i_max": 3.0})
    assert core.tick(feed.sample()).i_cmd == 4.0  # the rejected ones never applied


def msgspec_replace(struct, **changes):
    import msgspec

    return msgspec.structs.replace(struct, **changes)


def test_validate_controller_returns_the_struct(cfg):
    assert validate_controller(cfg.controller) == cfg.controller


# --------------------------------------------------------------------------- faults
def _run_fault(cfg, inject, *, active=True, warm=30):
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed, warm)
    if active:
        core.start()
    o = core.tick(feed.sample())
    assert o.fault == 0, o.fault_reason
    o = inject(core, feed)
    return core, feed, o


def _bad(**fields):
    def inject(core, feed):
        s = feed.sample()
        for k, v in fields.items():
            setattr(s, k, v)
        return core.tick(s)

    return inject


FAULT_CASES = [
    ("link", _bad(status=STATUS_LINK_LOST), R.FAULT_LINK, "status"),
    ("nan pot", _bad(u_pot=math.nan), R.FAULT_NAN, "u_pot"),
    ("inf load cell", _bad(u_lc_dt=math.inf), R.FAULT_NAN, "u_lc_dt"),
    ("nan accel", _bad(acc_x=math.nan), R.FAULT_NAN, "acc_x"),
    ("nan gyro", _bad(gyr_z=-math.inf), R.FAULT_NAN, "gyr_z"),
    ("nan t_dev", _bad(t_dev=math.nan), R.FAULT_NAN, "t_dev"),
    ("seq gap", _bad(seq=10_000), R.FAULT_SEQ_GAP, "seq"),
    ("seq backwards", _bad(seq=3), R.FAULT_SEQ_GAP, "seq"),
    ("t_dev stuck", _bad(t_dev=0.0), R.FAULT_TIME, "t_dev"),
    ("pot voltage", _bad(u_pot=5.5), R.FAULT_SENSOR_RANGE, "u_pot"),
    ("monitor voltage", _bad(u_imon=-4.2), R.FAULT_SENSOR_RANGE, "u_imon"),
    # the myRIO's full code: the cable force is beyond what the cell's input reads (1.70 kN), so beyond the limit too
    ("load cell saturated", _bad(u_lc_dt=4.99878), R.FAULT_SENSOR_RANGE, "end of the drive-train load cell's input"),
]


def test_a_load_cell_just_below_its_saturation_reads_a_force_and_the_study_mode_lifts_it(cfg):
    """1.69 kN is read (below safety.f_cable_max 2500 N); the same signal at u_sat faults on the rig's limits only."""
    lc, g = cfg.calibration.load_cell_dt, cfg.testbed.g
    below = K.f_dt_volts(1690.0, lc, g)
    assert below < lc.u_sat < K.f_dt_volts(1700.0, lc, g)
    core, feed, o = _run_fault(cfg, _bad(u_lc_dt=below))
    assert o.fault == 0, o.fault_reason
    core = ControlCore(
        cfg.testbed, cfg.drivetrain, cfg.calibration, cfg.estimator, cfg.controller, cfg.safety, 1e-3, study_i_max=60.0
    )
    feed = Feeder(cfg)
    settle(core, feed, 30)
    core.start()
    s = feed.sample()
    s.u_lc_dt = lc.u_sat
    assert core.tick(s).fault == 0


@pytest.mark.parametrize("name, inject, code, word", FAULT_CASES, ids=[c[0] for c in FAULT_CASES])
def test_sample_faults(cfg, name, inject, code, word):
    core, feed, o = _run_fault(cfg, inject)
    assert o.fault == code, o.fault_reason
    assert word in o.fault_reason
    assert o.i_cmd == 0.0 and not o.active


def test_stale_sequence(cfg):
    def inject(core, feed):
        s = feed.sample()
        o = core.tick(s)
        for _ in range(cfg.safety.stale_ticks - 1):
            o = core.tick(s)
            assert o.fault == 0
        return core.tick(s)

    _, _, o = _run_fault(cfg, inject)
    assert o.fault == R.FAULT_STALE and "unchanged" in o.fault_reason


def test_no_sample_while_running_is_stale(cfg):
    core = core_for(cfg)
    assert core.tick(Sample()).fault == 0  # idle before data: not a fault
    core.start()
    o = core.tick(Sample())
    assert o.fault == R.FAULT_STALE and o.i_cmd == 0.0


def test_time_jump(cfg):
    _, _, o = _run_fault(cfg, _bad(t_dev=1000.0))
    assert o.fault == R.FAULT_TIME


STATE_CASES = [
    ("foot high", dict(x_f=0.2225, length=0.3), {}, R.FAULT_RANGE_X_F, "x_f"),
    ("hip high", dict(length=0.4), {"safety.x_h_max": 0.3}, R.FAULT_RANGE_X_H, "x_h"),
    ("knee", dict(length=0.485), {}, R.FAULT_RANGE_PHI, "phi"),
    ("carriage", dict(x_bs=0.5), {}, R.FAULT_RANGE_X_BS, "x_bs"),
    # 100 N past a limit the cell's input can read (4.7 V; the shipped 2500 N lies beyond its 1.70 kN end, where the
    # sample faults first: "load cell saturated" above)
    ("cable force", dict(f_dt=1600.0), {"safety.f_cable_max": 1500.0}, R.FAULT_CABLE_FORCE, "f_dt"),
    ("current", dict(i=13.0), {}, R.FAULT_CURRENT, "i_meas"),
]


@pytest.mark.parametrize("name, state, over, code, word", STATE_CASES, ids=[c[0] for c in STATE_CASES])
def test_state_faults(cfg, name, state, over, code, word):
    c2 = C.replace(cfg, over) if over else cfg
    core, feed = core_for(c2), Feeder(c2)
    settle(core, feed)
    core.start()
    pose(core, state.get("length", 0.2))
    for _k in range(100):
        o = core.tick(feed.sample(**state))
        if o.fault:
            break
    assert o.fault == code, o.fault_reason
    assert word in o.fault_reason and o.i_cmd == 0.0


def test_estimate_invalid_while_running(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    core.tick(feed.sample(acc=0.0))  # free fall from power-up: no attitude yet
    assert core.out.fault == 0 and not core.out.est_valid
    core.start()
    o = core.tick(feed.sample(acc=0.0))
    assert o.fault == R.FAULT_ESTIMATE and o.i_cmd == 0.0


def test_stall_limit_fault(cfg):
    c2 = C.replace(cfg, {"controller.stall_limit": 1})
    core, feed = core_for(c2), Feeder(c2)
    settle(core, feed)
    core.start()
    for _ in range(2100):
        o = core.tick(feed.sample())
        if o.fault:
            break
    assert o.fault == R.FAULT_STALL_LIMIT and o.stall_count == 1


def test_non_finite_command_is_caught(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed)
    core.start()
    core.a_per_n = math.nan  # sabotage the feed-forward gain
    o = core.tick(feed.sample())
    assert o.fault == R.FAULT_COMMAND and o.i_cmd == 0.0


def test_fault_latches_until_cleared_and_stops_the_controller(cfg):
    core, feed, o = _run_fault(cfg, _bad(u_pot=math.nan))
    assert o.fault == R.FAULT_NAN
    reason = o.fault_reason
    for _ in range(20):
        o = core.tick(feed.sample())  # good data again
    assert o.fault == R.FAULT_NAN and o.fault_reason == reason and o.i_cmd == 0.0
    core.start()  # starting while latched still gives no current
    assert core.tick(feed.sample()).i_cmd == 0.0
    core.clear_fault()
    o = core.tick(feed.sample())
    assert o.fault == 0 and o.fault_reason == "" and not o.active and o.i_cmd == 0.0
    core.start()
    assert core.tick(feed.sample()).i_cmd == 10.5


def test_the_registry_names_every_fault_code_once():
    """control.row is the one registry: each FAULT_* constant there has a name, no two share a number."""
    consts = {k: v for k, v in vars(R).items() if k.startswith("FAULT_") and isinstance(v, int)}
    assert len(set(consts.values())) == len(consts), consts
    assert set(consts.values()) == set(R.FAULT_NAMES)
    assert R.fault_name(R.FAULT_RT_LOST) == "RT loop lost" and R.fault_name(4242) == "fault 4242"


# --------------------------------------------------------------------------- thermal in the loop
def test_holding_at_rest_derates_the_command(cfg):
    c2 = C.replace(cfg, {"controller.stall_timeout": 600.0})
    core, feed = core_for(c2), Feeder(c2)
    settle(core, feed)
    core.start()
    for _ in range(12000):
        o = core.tick(feed.sample(i=0.0))
    assert o.phase == PUSH and o.i2t > 0.7
    assert o.i_limit < 10.5 and o.i_cmd == o.i_limit


# --------------------------------------------------------------------------- tare, modes
def test_tare_zeroes_offsets_and_gyro_bias(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    rows = []
    for _ in range(200):
        s = feed.sample(x_f=0.004, f_dt=37.0, f_grf=19.0, psi_dot=0.01)
        rows.append(_copy(s))
    core.tare(rows, f_grf=19.0)
    o = settle(core, feed, 30, x_f=0.004, f_dt=37.0, f_grf=19.0, psi_dot=0.01)
    assert o.x_f == pytest.approx(0.0, abs=1e-9)
    assert o.f_dt == pytest.approx(0.0, abs=1e-6)
    assert o.f_grf == pytest.approx(19.0, abs=1e-6)
    assert o.psi_dot == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError):
        core.tare([])


def _copy(s):
    t = Sample()
    t.copy_from(s)
    return t


def test_pid_force_mode_has_no_feed_forward(cfg):
    c2 = C.replace(cfg, {"controller.mode": "pid_force"})
    core, feed = core_for(c2), Feeder(c2)
    settle(core, feed, f_dt=300.0)
    core.start()
    o = core.tick(feed.sample(f_dt=300.0))
    assert o.i_ff == 0.0 and o.i_pid > 0.0
    assert o.i_cmd == pytest.approx(o.i_pid + o.i_comp)


def test_sea_position_mode(cfg):
    c2 = C.replace(cfg, {"drivetrain.layout": "series_elastic", "controller.mode": "sea_position"})
    core, feed = core_for(c2), Feeder(c2)
    # spring length 0.06 m -> k_sea (0.06 - 0.05) = 200 N
    o = settle(core, feed, x_bs=0.20, x_c2=0.14)
    assert o.f_dt == pytest.approx(200.0, abs=0.5)
    core.start()
    o = core.tick(feed.sample(x_bs=0.20, x_c2=0.14))
    delta_des = 0.05 + o.f_des / 20000.0
    assert o.i_ff == 0.0
    assert o.i_pid == pytest.approx(2000.0 * (delta_des - (o.x_bs - o.x_c2)), abs=1e-6)
    assert o.f_err_int == pytest.approx(abs(o.f_des - o.f_dt) * DT)


def test_steady_ticks_do_not_grow_memory(cfg):
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed, 200)
    core.start()
    for _ in range(200):
        core.tick(feed.sample(length=0.3))
    s = feed.sample(length=0.3)
    before = sys.getallocatedblocks()
    for _k in range(2000):
        s.seq += 1
        s.t_dev += DT
        core.tick(s)
    assert sys.getallocatedblocks() - before < 20


# --------------------------------------------------------------------------- any input
weird_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-10, 10),
    st.sampled_from([0.0, -0.0, 5.0, -4.0, 1e308, -1e308, math.nan, math.inf]),
)
weird_int = st.one_of(st.integers(-40000, 40000), st.integers(-(2**62), 2**62), st.sampled_from([32767, -32768]))


_CFGS: dict = {}


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    rows=st.lists(
        st.fixed_dictionaries(
            {
                "u_pot": weird_float,
                "u_lc_dt": weird_float,
                "u_lc_grf": weird_float,
                "u_imon": weird_float,
                "u_pot_c2": weird_float,
                "acc_x": weird_int,
                "acc_y": weird_int,
                "acc_z": weird_int,
                "gyr_z": weird_int,
                "enc_m": weird_int,
                "t_dev_step": weird_float,
                "seq_step": st.integers(-2, 15),
                "status": st.sampled_from([0, 0, 0, 1, 8]),
            }
        ),
        min_size=1,
        max_size=12,
    ),
    mode=st.sampled_from(["vmc", "pid_force"]),
    pid=st.booleans(),
)
def test_any_input_gives_a_bounded_finite_current_or_a_fault(cfg, rows, mode, pid):
    key = (mode, pid)
    if key not in _CFGS:
        _CFGS[key] = C.replace(cfg, {"controller.mode": mode, "controller.pid.enabled": pid})
    c2 = _CFGS[key]
    core, feed = core_for(c2), Feeder(c2)
    settle(core, feed, 25)
    core.start()
    s = feed.sample()
    core.tick(s)
    i_max = c2.controller.i_max
    for r in rows:
        for k in (
            "u_pot",
            "u_lc_dt",
            "u_lc_grf",
            "u_imon",
            "u_pot_c2",
            "acc_x",
            "acc_y",
            "acc_z",
            "gyr_z",
            "enc_m",
            "status",
        ):
            setattr(s, k, r[k])
        s.seq += r["seq_step"]
        s.t_dev = s.t_dev + r["t_dev_step"] if math.isfinite(r["t_dev_step"]) else r["t_dev_step"]
        o = core.tick(s)
        assert math.isfinite(o.i_cmd)
        assert abs(o.i_cmd) <= i_max
        if o.fault:
            assert o.i_cmd == 0.0 and o.fault_reason


# --------------------------------------------------------------------------- the benchmark's recorded-like input
def test_synthetic_hop_runs_clean_and_estimates_within_a_degree(cfg):
    """The benchmark's input: no faults, the schedule switches every hop, ψ within 1° RMS away from impacts."""
    from hopperd.bench import control_core as B

    rest = 300
    samples = B.synth_samples(cfg, 3000, DT, seed=3, rest=rest)
    kin = [(0.0, 0.2, 3)] * rest + B.hop_kinematics(3000, DT)
    core = core_for(cfg)
    for s in samples[:rest]:
        core.tick(s)
    core.tare(samples[rest - 200 : rest])
    core.start()
    errs, phases, near = [], [], 0
    for k, s in enumerate(samples[rest:], start=rest):
        o = core.tick(s)
        assert o.fault == 0, o.fault_reason
        assert abs(o.i_cmd) <= cfg.controller.i_max
        phases.append(o.phase)
        near = 40 if o.imu_spike else max(0, near - 1)
        if not near:
            errs.append(math.degrees(o.psi - laws.psi_from_length(kin[k][1], cfg.testbed.l1)))
    rms = math.sqrt(sum(e * e for e in errs) / len(errs))
    assert rms < 1.0, rms
    switches = sum(1 for a, b in zip(phases, phases[1:], strict=False) if a != b)
    assert switches >= 6  # about two switches per 0.71 s hop


def test_bench_main_prints_one_json_line(capsys):
    import json

    from hopperd.bench import control_core as B

    assert B.main(["--ticks", "300"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    figures = json.loads(last)
    assert figures["bench"] == "control" and figures["ticks"] == 300
    assert {"median_us", "p99_us", "max_us"} <= set(figures)


# --------------------------------------------------------------------------- the measured period
def test_timers_pid_and_i2t_integrate_the_measured_period(cfg):
    """A tick that came 3 ms after the last one counts 3 ms (ros2_control's update period), not the nominal 1 ms."""
    runs = {}
    for period in (None, 0.003):
        core, feed = core_for(cfg), Feeder(cfg)
        settle(core, feed)
        core.start()
        core.tick(feed.sample(), None)
        t0, used0 = core.out.t_phase, core.thermal.used
        o = core.tick(feed.sample(), period)
        runs[period] = (o.t_phase - t0, core.thermal.used - used0, o.i_cmd)
    (dt_nom, used_nom, i_nom), (dt_late, used_late, _) = runs[None], runs[0.003]
    assert dt_nom == pytest.approx(1e-3) and dt_late == pytest.approx(3e-3)
    assert i_nom > cfg.controller.thermal.i_cont  # the budget fills at this current
    assert used_late == pytest.approx(3.0 * used_nom, rel=1e-6)


@pytest.mark.parametrize(
    "period, counted", [(math.nan, 1e-3), (-0.002, 1e-3), (0.0, 1e-3), (math.inf, 0.02), (5.0, 0.02)]
)
def test_an_implausible_period_counts_as_nominal_or_as_the_longest_sample_age(cfg, period, counted):
    """NaN, zero or negative: the nominal dt; longer than safety.max_sample_age (0.02 s): that long, no more."""
    core, feed = core_for(cfg), Feeder(cfg)
    settle(core, feed)
    core.start()
    core.tick(feed.sample())
    t0 = core.out.t_phase
    o = core.tick(feed.sample(), period)
    assert o.t_phase - t0 == pytest.approx(counted) and math.isfinite(o.i_cmd)
