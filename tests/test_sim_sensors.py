"""Sensor and ESCON models: exact inverses of the calibrations, quantization, IMU, spikes, faults, reproducibility."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from control import calibration as K
from control.estimator import ACCEL_LSB_PER_G, GYRO_LSB_PER_DPS
from hopperd import config as C
from sim_backend.physics import layout as L
from sim_backend.physics.machine import SimMachine
from sim_backend.physics.simulate import simulate

pytestmark = pytest.mark.unit

QUIET = {
    "pot_v": 0.0,
    "load_cell_v": 0.0,
    "current_monitor_v": 0.0,
    "accel_g": 0.0,
    "gyro_dps": 0.0,
    "gyro_bias_dps": 0.0,
    "spike_prob": 0.0,
}


def _quiet(**over):
    sim = {"noise": dict(QUIET)}
    for k, v in over.items():
        sim[k] = v
    return C.load(overrides={"sim": sim})


def test_pot_is_the_inverse_of_its_calibration():
    cfg = _quiet()
    m = SimMachine(cfg)
    pot = cfg.calibration.pot
    x_f = (m.sample.u_pot - pot.u_zero) * pot.m_per_v  # control's calibration
    lsb = (pot.u_max - pot.u_min) / (2**pot.adc_bits - 1)
    assert abs(x_f - m.b[L.B_X_F]) <= 0.5 * lsb * pot.m_per_v + 1e-12
    # quantized: an exact ADC level
    code = (m.sample.u_pot - pot.u_min) / lsb
    assert code == pytest.approx(round(code), abs=1e-9)


def test_load_cells_invert_3_4_and_3_8():
    cfg = _quiet()
    m = SimMachine(cfg)
    m.command(6.0, True)
    for _ in range(1500):
        m.tick()
    lc, lg, g = cfg.calibration.load_cell_dt, cfg.calibration.load_cell_grf, cfg.testbed.g
    assert (m.p[L.P_LC_DT_K], m.p[L.P_LC_GRF_K]) == (K.load_cell_gain(lc, g), K.load_cell_gain(lg, g))  # one slope
    s = m.sample
    f_dt = K.f_dt_raw(s.u_lc_dt, lc, g)  # (3.4), control's calibration
    f_grf = K.f_grf(s.u_lc_grf, lg, g)  # (3.8)
    assert m.b[L.B_F_CABLE] > 100
    assert f_dt == pytest.approx(m.b[L.B_F_CABLE], rel=1e-9)
    assert f_grf == pytest.approx(m.b[L.B_F_GRF], rel=1e-9)
    # at rest the cell still carries the mechanical pre-load: U corresponds to F_pl, not to 0
    m2 = SimMachine(cfg)
    u0 = m2.sample.u_lc_dt
    assert K.load_cell_gain(lc, g) * (u0 - lc.u_zero) == pytest.approx(lc.f_preload)
    assert 0.0 < u0 < 5.0 and 0.0 < m2.sample.u_lc_grf < 5.0  # inside the DAQ's 0-5 V (the thesis, after 3.9)


def test_current_monitor_scaling_clip_and_quantization():
    cfg = _quiet()
    m = SimMachine(cfg)
    im = cfg.calibration.current_monitor
    m.command(6.0, True)
    for _ in range(20):
        m.tick()
    i_meas = (m.sample.u_imon - im.u_offset) * im.a_per_v
    lsb_a = (im.u_max - im.u_min) / (2**im.adc_bits - 1) * im.a_per_v
    assert abs(i_meas - m.b[L.B_I_ACT]) <= 0.5 * lsb_a + 1e-9
    cfg2 = C.load(overrides={"sim": {"noise": QUIET}, "calibration": {"current_monitor": {"a_per_v": 1.0}}})
    m2 = SimMachine(cfg2)
    m2.command(10.0, True)
    for _ in range(20):
        m2.tick()
    assert m2.sample.u_imon == pytest.approx(im.u_max)  # 10 A at 1 A/V clips at +4 V


def test_imu_at_rest_reads_gravity_along_the_thigh():
    cfg = _quiet()
    m = SimMachine(cfg)
    psi = m.b[L.B_PSI]
    lsb = ACCEL_LSB_PER_G[cfg.calibration.imu.accel_range_g]
    s = m.sample
    assert s.acc_x == round(math.cos(psi) * lsb)
    assert s.acc_y == round(math.sin(psi) * lsb)
    assert s.acc_z == 0 and s.gyr_z == 0
    # psi from (3.3): x_h - x_f = 2 l1 cos psi
    assert math.cos(psi) == pytest.approx((m.b[L.B_X_H] - m.b[L.B_X_F]) / (2 * cfg.testbed.l1))


def test_imu_free_fall_reads_zero_and_gyro_is_psi_dot():
    cfg = C.load(overrides={"sim": {"noise": QUIET, "friction": {"enabled": False}, "drivetrain": "ideal_torque"}})
    m = SimMachine(cfg)
    m.reset(x_h=0.45, x_f=0.1, v_h=0.0, v_f=0.2)  # folding (L shrinking) in free fall
    m.tick()
    lsb_g = GYRO_LSB_PER_DPS[cfg.calibration.imu.gyro_range_dps]
    lsb_a = ACCEL_LSB_PER_G[cfg.calibration.imu.accel_range_g]
    assert abs(m.sample.acc_x) < 0.01 * lsb_a and abs(m.sample.acc_y) < 0.01 * lsb_a  # ~0 g in flight
    psi_dot = m.b[L.B_PSI_DOT]
    assert psi_dot > 0  # psi grows as the leg folds
    assert m.sample.gyr_z == round(math.degrees(psi_dot) * lsb_g)


def test_gyro_bias_and_int16_saturation():
    cfg = C.load(
        overrides={
            "sim": {"noise": dict(QUIET, gyro_bias_dps=10.0)},
            "calibration": {"imu": {"gyro_range_dps": 250, "accel_range_g": 2}},
        }
    )
    m = SimMachine(cfg)
    assert m.sample.gyr_z == round(10.0 * 131.0)
    m.reset(x_h=0.45, x_f=0.1, v_h=0.0, v_f=10.0)  # absurd fold rate: saturates
    m.tick()
    assert m.sample.gyr_z == 32767


def test_impact_spikes_on_landing():
    cfg = C.load(
        overrides={
            "sim": {"noise": dict(QUIET, spike_prob=1.0, spike_g=8.0, spike_ticks_max=1), "drivetrain": "ideal_torque"}
        }
    )
    m = SimMachine(cfg)
    tb = cfg.testbed
    m.reset(x_h=0.2 + 0.3 + 0.01, x_f=0.01, v_h=-0.5, v_f=-0.5)
    acc = []
    landed_at = None
    for k in range(100):
        m.tick()
        acc.append(abs(m.sample.acc_x) + abs(m.sample.acc_y))
        if landed_at is None and m.b[L.B_F_GRF] > 0:
            landed_at = k
    lsb = ACCEL_LSB_PER_G[cfg.calibration.imu.accel_range_g]
    assert landed_at is not None
    assert acc[landed_at] > 4 * lsb, f"spike on landing: {acc[landed_at]} counts"
    assert tb.l1 > 0


def test_spike_storm_injection():
    cfg = C.load(overrides={"sim": {"noise": dict(QUIET, spike_prob=0.5, spike_dps=600.0)}})
    m = SimMachine(cfg)
    m.inject("spike_storm", True)
    spikes = 0
    for _ in range(200):
        m.tick()
        spikes += abs(m.sample.gyr_z) > 300 * 16.4
    assert 40 < spikes < 200, f"{spikes} spike samples in 200 ticks"


def test_sequence_and_device_time():
    m = SimMachine(C.load())
    assert m.sample.seq == 0 and m.sample.t_dev == 0.0
    for k in range(1, 6):
        m.tick()
        assert m.sample.seq == k
        assert m.sample.t_dev == pytest.approx(k * m.dt, abs=1e-15)


# --------------------------------------------------------------------------- ESCON
def _escon(**escon):
    return SimMachine(C.load(overrides={"sim": {"escon": escon, "noise": QUIET}}))


def test_escon_first_order_lag():
    m = _escon()
    tau = m.cfg.sim.escon.tau_i
    m.command(4.0, True)
    m.tick()  # 1 ms = 3.33 tau
    assert m.b[L.B_I_ACT] == pytest.approx(4.0 * (1 - math.exp(-m.dt / tau)), rel=1e-9)


def test_escon_supply_limit_and_disable():
    m = _escon()
    m.command(50.0, True)
    for _ in range(5):
        m.tick()
    assert m.b[L.B_I_ACT] == pytest.approx(m.cfg.drivetrain.i_supply_max, rel=1e-6)
    m.command(5.0, False)
    m.tick()
    assert m.b[L.B_I_ACT] == 0.0 and not m.sample.ready


def test_escon_voltage_limit_with_back_emf():
    m = _escon()
    m.command(10.0, True)
    m.b[L.B_V_BS] = 0.35  # omega_M = 0.35 * 4765 = 1668 rad/s: back-EMF 22.8 V of 24 V
    for _ in range(1):
        m.tick()
    omega = m.b[L.B_V_BS] * m.p[L.P_N_GEAR]
    i_max_v = (m.cfg.drivetrain.u_supply - m.cfg.drivetrain.k_e * omega) / m.cfg.drivetrain.r_m
    assert m.b[L.B_I_ACT] <= i_max_v + 1e-6
    assert m.b[L.B_I_ACT] < 10.0 * 0.99  # the voltage limit, not the set value, bounds it


def test_escon_faults_ripple_sag_drive_fault():
    m = _escon()
    m.command(4.0, True)
    m.inject("ripple", 1.0)
    vals = []
    for _ in range(200):
        m.tick()
        vals.append(m.b[L.B_I_ACT])
    assert max(vals) - min(vals) > 1.5  # +-1 A around 4 A
    m.inject("ripple", 0.0)
    m.inject("sag", 0.5)
    for _ in range(10):
        m.tick()
    assert m.b[L.B_I_ACT] == pytest.approx(2.0, rel=1e-6)
    m.inject("drive_fault", True)
    m.tick()
    assert m.b[L.B_I_ACT] == 0.0 and not m.sample.ready and m.sample.status != 0


# --------------------------------------------------------------------------- reproducibility
def _run(seed):
    from control.core import ControlCore

    cfg = C.load()
    core = ControlCore(
        cfg.testbed, cfg.drivetrain, cfg.calibration, cfg.estimator, cfg.controller, cfg.safety, 1.0 / cfg.loop.rate_hz
    )
    core.start()
    return simulate(cfg, lambda s: core.tick(s).i_cmd, 1.0, seed=seed)


def test_same_seed_same_trace_bit_identical():
    a, b, c = _run(7), _run(7), _run(8)
    for name, arr in a.arrays().items():
        assert np.array_equal(arr, b.arrays()[name]), name
    assert not np.array_equal(a.x_h, c.x_h)  # noise reaches the controller, so the motion differs


REF_SCRIPT = r"""
import json, sys
from hopperd import config as C
from sim_backend.physics import layout as L
from sim_backend.physics.machine import SimMachine
m = SimMachine(C.load())
m.command(8.0, True)
rows = []
for k in range(25):
    m.tick()
    s = m.sample
    rows.append([float(m.ba[0][n]) for n in L.B_NAMES])
print(json.dumps(rows))
"""


def test_pure_python_reference_path_matches_compiled():
    """The same equations run un-jitted (NUMBA_DISABLE_JIT=1) give the compiled results."""
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", REF_SCRIPT], env=env, capture_output=True, text=True, check=True)
    ref = np.array(__import__("json").loads(out.stdout))
    m = SimMachine(C.load())
    m.command(8.0, True)
    rows = []
    for _ in range(25):
        m.tick()
        rows.append([float(m.ba[0][n]) for n in L.B_NAMES])  # every field (int64 ones too)
    got = np.array(rows)
    diff = np.max(np.abs(got - ref) / (np.abs(ref) + 1e-9))
    assert diff < 1e-9, f"max relative difference compiled vs reference {diff:.3e}"
