"""Plant physics (PHYSICS.md §2): energy conservation, template frequency, free fall, static equilibrium, hand
values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hopperd import config as C
from sim_backend.physics import friction, kernel, plant
from sim_backend.physics import layout as L
from sim_backend.physics.machine import SimMachine
from sim_backend.physics.pack import ideal_torque_gain

pytestmark = pytest.mark.unit


def _cfg(**sim):
    return C.load(overrides={"sim": sim} if sim else None)


def _run(m: SimMachine, n: int, each=None):
    for _ in range(n):
        m.tick()
        if each is not None:
            each(m)


# --------------------------------------------------------------------------- "Done when" physics
def test_energy_is_conserved_without_friction_and_dampers():
    """Free motion and bouncing on the stops' springs for 10 s: drift < 0.1 % of the energy."""
    cfg = _cfg(drivetrain="ideal_torque", friction={"enabled": False}, contacts={"dampers": False})
    m = SimMachine(cfg)
    tb = cfg.testbed
    # stretched leg dropped from x_h = 0.5 with some folding velocity: it lands, folds, hits the
    # hip stop, the fold limit, the knee stop, bounces on all of them
    m.reset(x_h=0.5, x_f=0.5 - 0.95 * tb.l_max, v_h=-0.5, v_f=0.3)
    e0 = m.energy()
    energies = np.empty(10_000)
    contacts = {"ground": 0, "hip stop": 0, "knee stop": 0}
    b = m.b

    def each(mm):
        energies[each.k] = mm.energy()
        each.k += 1
        contacts["ground"] += b[L.B_F_GRF] > 0
        contacts["hip stop"] += b[L.B_F_HS] > 0
        contacts["knee stop"] += b[L.B_F_KS] > 0

    each.k = 0
    _run(m, 10_000, each)
    drift = np.max(np.abs(energies - e0)) / abs(e0)
    assert all(v > 0 for v in contacts.values()), f"the run must touch every stop: {contacts}"
    assert drift < 1e-3, f"energy drift {100 * drift:.4f} % of E0 = {e0:.4f} J (limit 0.1 %), contact ticks {contacts}"


def test_ideal_torque_leg_oscillates_at_template_frequency():
    """Torque law (2.47)/(4.6) on the ideal torque source, foot held down: omega = sqrt(k_v/m) within 2 %."""
    cfg = C.load(
        overrides={
            "sim": {"drivetrain": "ideal_torque", "friction": {"enabled": False}, "contacts": {"foot_clamp": True}}
        }
    )
    tb, ctl = cfg.testbed, cfg.controller
    m_t, l0, g, l1 = ctl.m, ctl.l0, tb.g, tb.l1
    l_eq = 0.25  # the template's equilibrium, l0 - m g / k_v, low in the stroke (see the docstring below)
    k_v = m_t * g / (l0 - l_eq)
    m_red = tb.m1 + 0.75 * tb.m2 + 0.25 * tb.m3
    w_h = (tb.m1 + tb.m2 + tb.m3 / 2) * g
    k_tau = ideal_torque_gain(cfg.drivetrain)
    m = SimMachine(cfg)
    m.reset(x_h=l_eq + 0.01)

    xs = np.empty(10_000)
    for k in range(10_000):
        x_h, x_f, phi = m.b[L.B_X_H], m.b[L.B_X_F], m.b[L.B_PHI]
        # the test's reference torque law (2.47) = (4.6), on the true state
        tau = 2 * math.cos(phi / 2) * l1 * ((k_v * (l0 - x_h + x_f) - m_t * g) / m_t * m_red + w_h)
        m.command(tau / k_tau, True)
        m.tick()
        xs[k] = m.b[L.B_X_H]
    y = xs - xs.mean()
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    # sub-tick crossing times by linear interpolation
    t_cross = (up + (-y[up]) / (y[up + 1] - y[up])) * m.dt
    omega = 2 * math.pi / np.mean(np.diff(t_cross))
    omega0 = math.sqrt(k_v / m_t)
    # The exact plant has the hip mass M11 = m1 + m3/4 + 5 m2/8 + G(L) where the law assumes m_red;
    # linearised at L_eq the frequency is omega0 sqrt(m_red / M11(L_eq)).
    _ll, _c, c2 = plant.leg_geometry.py_func(l_eq, 0.0, m.pa[0])
    gg, _ = plant.g_of_l.py_func(l_eq, c2, m.pa[0])
    omega_exact = omega0 * math.sqrt(m_red / (m.p[L.P_M11] + gg))
    err = omega / omega0 - 1
    assert len(up) >= 8
    assert abs(err) < 0.02, f"omega {omega:.4f} rad/s vs omega0 {omega0:.4f}: {100 * err:+.2f} % (limit 2 %)"
    assert abs(omega / omega_exact - 1) < 0.005, (
        f"omega {omega:.4f} vs the exact-plant linearisation {omega_exact:.4f} rad/s"
    )


def _stribeck_ref(v, s, gain):
    """(3.30), written out independently of the kernel."""
    return (s.f_c + (s.f_s - s.f_c) * math.exp(-(abs(v / s.v_s) ** s.delta))) * math.tanh(gain * v) + s.f_v * v


def test_free_fall_of_stretched_leg_matches_one_dof_integration():
    """Stretched leg from x_h = 0.5 m with bearing friction vs RK4 of m_tot x'' = -m_tot g - F_fr,h - F_fr,f.

    The foot carriage's friction is larger per unit mass than the hip's, so a free knee would
    fold in the fall; a constant knee torque holds the leg stretched against the knee stop (as
    the taut cable does on the rig), and the leg falls as one body.
    """
    cfg = _cfg(drivetrain="ideal_torque")
    tb, fr = cfg.testbed, cfg.sim.friction
    m = SimMachine(cfg)
    m.reset(x_h=0.5, x_f=0.5 - tb.l_max)
    c_stop = math.sqrt(tb.l1**2 - tb.l_max**2 / 4)
    m.command(20.0 * 2 * c_stop / ideal_torque_gain(cfg.drivetrain), True)  # tau/(2c) = 20 N into the stop
    m_tot = tb.m1 + tb.m3 + tb.m4 + 2 * tb.m2

    def acc(v):
        return -tb.g - (_stribeck_ref(v, fr.hip, fr.tanh_gain) + _stribeck_ref(v, fr.foot, fr.tanh_gain)) / m_tot

    x, v, h = 0.5, 0.0, 1e-5
    ref = []
    n_per_tick = round(m.dt / h)
    sim = []
    while m.b[L.B_X_F] > 0.005:  # until just before the foot lands
        m.tick()
        for _ in range(n_per_tick):
            k1v, k1x = acc(v), v
            k2v, k2x = acc(v + 0.5 * h * k1v), v + 0.5 * h * k1v
            k3v, k3x = acc(v + 0.5 * h * k2v), v + 0.5 * h * k2v
            k4v, k4x = acc(v + h * k3v), v + h * k3v
            x += h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x)
            v += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        ref.append(x)
        sim.append(m.b[L.B_X_H])
    err = np.max(np.abs(np.array(sim) - np.array(ref)))
    assert len(sim) > 100, "the fall must last a while"
    assert m.b[L.B_F_KS] > 0, "the leg must stay on its knee stop"
    assert err < 1e-3, f"max |x_h - x_ref| = {1e3 * err:.3f} mm over {len(sim)} ms (limit 1 mm)"


@pytest.mark.parametrize("friction", [True, False])
def test_static_equilibrium_on_the_hip_stop_does_not_drift(friction):
    """Full machine at rest (drive enabled, zero current): no velocity drift over 2 s."""
    m = SimMachine(_cfg(friction={"enabled": friction}))
    x0 = (m.b[L.B_X_H], m.b[L.B_X_F], m.b[L.B_X_BS])
    m.command(0.0, True)
    vmax = 0.0
    for _ in range(2000):
        m.tick()
        vmax = max(vmax, abs(m.b[L.B_V_H]), abs(m.b[L.B_V_F]), abs(m.b[L.B_V_BS]))
    dx = max(abs(m.b[L.B_X_H] - x0[0]), abs(m.b[L.B_X_F] - x0[1]), abs(m.b[L.B_X_BS] - x0[2]))
    assert vmax < 1e-9 and dx < 1e-9, f"max |v| = {vmax:.3e} m/s, position drift {dx:.3e} m"


# --------------------------------------------------------------------------- hand values
def test_rest_pose_carries_the_generalized_weights():
    """At rest the ground carries (m4 + m2 + m3/2) g = 5.709 N, the hip stop (m1 + m2 + m3/2) g = 13.98 N."""
    m = SimMachine(_cfg())
    assert m.b[L.B_F_GRF] == pytest.approx((0.297 + 0.135 + 0.15) * 9.81, rel=1e-9)
    assert m.b[L.B_F_HS] == pytest.approx((1.102 + 0.135 + 0.15) * 9.81, rel=1e-6)
    # cubic ground (3.27): p = (F / a_g)^(1/3) = 2.837 mm
    assert -m.b[L.B_X_F] == pytest.approx((5.70942 / 0.25e9) ** (1 / 3), rel=1e-5)


def test_drivetrain_derived_constants():
    m = SimMachine(_cfg(friction={"screw_model": "stribeck"}))
    p = m.p
    assert p[L.P_M_DT] == pytest.approx(115.0, rel=0.01)  # (theta_M + theta_T + theta_bs/i_T^2)(i_T i_bs)^2
    assert p[L.P_ETA_F] == pytest.approx(0.81 * math.tan(0.31) / math.tan(0.37), rel=1e-12)  # (3.17)
    assert p[L.P_ETA_B] == pytest.approx(1 / (0.81 * math.tan(0.25) / math.tan(0.31)), rel=1e-12)  # (3.20)


def test_the_hopping_screw_model_321_has_no_friction_angle():
    """(3.21) as printed: tau_bs = F r_bs tan(alpha_bs) - F_bs,v. Before, rho_bs = 0.06 acted in it too and the
    default leg never reached x_h+ (every push ended in the stall timeout)."""
    p = SimMachine(_cfg(friction={"screw_model": "brake"})).p
    assert p[L.P_ETA_F] == pytest.approx(0.81, rel=1e-12) and p[L.P_ETA_B] == pytest.approx(1 / 0.81, rel=1e-12)
    assert p[L.P_K_IDEAL] == pytest.approx(314.159265 * 91 / 6 * 0.72 * 0.81 * 0.0136 * 0.034 * 0.9, rel=1e-6)


def test_g_of_l_hand_value():
    """G(0.3) with c = 0.2: (0.3 + 0.0675) 0.09 / (16 0.04) + theta_cm / 0.08."""
    m = SimMachine(_cfg())
    ll, c, c2 = plant.leg_geometry(0.3, 0.0, m.pa[0])
    assert c == pytest.approx(0.2)
    gg, gp = plant.g_of_l(ll, c2, m.pa[0])
    theta = 0.135 * (0.25**2 + 0.005**2) / 12
    assert gg == pytest.approx(0.3675 * 0.09 / 0.64 + theta / 0.08, rel=1e-9)
    # G'(L) against a central difference of G
    e = 1e-6
    g1, _ = plant.g_of_l(0.3 + e, 0.0625 - (0.3 + e) ** 2 / 4, m.pa[0])
    g0, _ = plant.g_of_l(0.3 - e, 0.0625 - (0.3 - e) ** 2 / 4, m.pa[0])
    assert gp == pytest.approx((g1 - g0) / (2 * e), rel=1e-6)


def test_stribeck_and_brake_hand_values():
    s = friction.stribeck
    assert s(0.0, 5, 4, 5, 0.001, 1, 800) == 0.0
    # v = v_s: (4 + 1 e^-1) tanh(0.8) + 5 v_s
    assert s(0.001, 5, 4, 5, 0.001, 1, 800) == pytest.approx((4 + math.exp(-1)) * math.tanh(0.8) + 0.005)
    assert s(0.5, 5, 4, 5, 0.001, 1, 800) == pytest.approx(4 + 2.5)  # Coulomb + viscous when sliding
    assert s(-0.5, 5, 4, 5, 0.001, 1, 800) == pytest.approx(-6.5)
    cfg = _cfg(friction={"screw_model": "brake"})
    m = SimMachine(cfg)
    # (3.21): tanh(30 v) k_bsv / exp(80 v)
    assert friction.screw_friction(-0.05, m.pa[0]) == pytest.approx(math.tanh(-1.5) * 10 / math.exp(-4))
    assert friction.screw_friction(0.05, m.pa[0]) == pytest.approx(math.tanh(1.5) * 10 / math.exp(4))


def test_contacts_are_one_sided():
    m = SimMachine(_cfg())
    p = m.pa[0]
    assert plant.ground_force(0.01, 0.0, p) == 0.0  # foot in the air
    assert plant.ground_force(-0.001, 10.0, p) == 0.0  # leaving fast: damping would pull, it must not
    assert plant.ground_force(-0.001, 0.0, p) == pytest.approx(0.25e9 * 1e-9)
    f_hs, f_ks, f_fold, f_fs = plant.stop_forces(0.1999, 0.0, 5.0, 0.0, 0.1999, 5.0, p)
    assert f_hs == 0.0  # hip leaving its stop fast
    f_hs, f_ks, f_fold, f_fs = plant.stop_forces(0.5, 0.06, 0.0, 0.0, 0.44, 0.0, p)
    assert f_ks == pytest.approx(2e5 * (0.44 - 2 * 0.25 * math.sin(math.pi / 3)))
    assert plant.cable_force(-0.001, 0.3, p) == 0.0  # a slack cable does not push


def test_motor_force_efficiency_depends_on_power_direction():
    m = SimMachine(_cfg())
    p = m.pa[0]
    k = m.p[L.P_K_FORCE]
    assert plant.motor_force(5.0, 0.1, p) == pytest.approx(5 * k * m.p[L.P_ETA_F])  # motor does work
    assert plant.motor_force(5.0, -0.1, p) == pytest.approx(5 * k * m.p[L.P_ETA_B])  # back-driven
    assert plant.motor_force(-5.0, -0.1, p) == pytest.approx(-5 * k * m.p[L.P_ETA_F])


def test_the_thesis_knee_stop_is_a_one_sided_rotational_damper():
    """sim.contacts.knee_stop damper (3.2.4, m-file d_knee = 100 N m s/rad): tau = d_knee dphi/dt against the
    extension past phi_max, no spring; on the leg length that is d_knee dL/dt / (dL/dphi)^2."""
    p = SimMachine(_cfg(contacts={"knee_stop": "damper"})).pa[0]
    l1, l_max = 0.25, 2 * 0.25 * math.sin(math.pi / 3)
    ll, ld = l_max + 1e-3, 0.2
    _, f_ks, _, _ = plant.stop_forces(0.5, 0.5 - ll, ld, 0.0, ll, ld, p)
    dl_dphi = l1 * math.cos(math.asin(ll / (2 * l1)))
    assert f_ks * ld == pytest.approx(100.0 * (ld / dl_dphi) ** 2)  # the power of tau = d_knee dphi/dt
    assert plant.stop_forces(0.5, 0.5 - ll, -ld, 0.0, ll, -ld, p)[1] == 0.0  # leaving the stop: nothing
    assert plant.stop_forces(0.5, 0.5 - ll, 0.0, 0.0, ll, 0.0, p)[1] == 0.0  # at rest past it: no spring
    shipped = SimMachine(_cfg()).pa[0]  # the rig's stop (a cable): the spring-damper, without the thesis' term
    assert plant.stop_forces(0.5, 0.5 - ll, 0.0, 0.0, ll, 0.0, shipped)[1] == pytest.approx(2e5 * 1e-3)


def test_the_thesis_efficiency_switches_by_the_direction_of_movement():
    """sim.friction.efficiency direction, (3.20): tan(alpha +- rho) by the sign of the carriage's velocity, eta_T a
    constant gain; power_flow (shipped) follows who does the work. They differ where the motor drives the carriage
    back: there (3.20) transmits more than the motor's own force, the thesis' direction-dependent asymmetry."""
    stribeck = {"friction": {"screw_model": "stribeck"}}
    m = SimMachine(_cfg(friction={"screw_model": "stribeck", "efficiency": "direction"}))
    p, k = m.pa[0], m.p[L.P_K_FORCE]
    dt = C.load().drivetrain
    fwd, back = dt.eta_t * dt.eta_fwd, dt.eta_t / dt.eta_back
    assert plant.motor_force(5.0, 0.1, p) == pytest.approx(5 * k * fwd)
    assert plant.motor_force(-5.0, 0.1, p) == pytest.approx(-5 * k * fwd)  # power flow would say back-driven
    assert plant.motor_force(-5.0, -0.1, p) == pytest.approx(-5 * k * back)  # power flow: -5 k fwd
    assert plant.motor_force(5.0, -0.1, p) == pytest.approx(5 * k * back)
    assert back > 1.0 > fwd
    pf = SimMachine(_cfg(**stribeck))
    assert plant.motor_force(-5.0, -0.1, pf.pa[0]) == pytest.approx(-5 * k * fwd)


# (x_h, x_f) of a reset: the rest pose (None), a folded leg with the foot lifted (was 2138 N of
# pre-stretch when psi0 came from the rest pose), a nearly stretched leg (was 17 mm of slack)
RESET_POSES = [None, (0.25, 0.10), (0.40, 0.0)]


@pytest.mark.parametrize("layout", ["load_cell", "series_elastic"])
@pytest.mark.parametrize("pose", RESET_POSES, ids=["rest", "folded", "stretched"])
def test_reset_leaves_the_cable_just_taut_at_any_pose(pose, layout):
    """(3.24) after a full reset to any pose: F_cable = 0 (no pre-stretch) and a 1 um pull of the cable's
    carriage gives k_c * 1 um at once (no slack)."""
    cfg = C.load(overrides={"drivetrain": {"layout": layout}})
    m = SimMachine(cfg)
    if pose is not None:
        m.reset(x_h=pose[0], x_f=pose[1])
        assert (m.b[L.B_X_H], m.b[L.B_X_F]) == pose
    assert m.b[L.B_F_CABLE] == pytest.approx(0.0, abs=1e-6), f"pre-stretched: F_cable {m.b[L.B_F_CABLE]:.6g} N at t = 0"
    end = L.B_X_C2 if layout == "series_elastic" else L.B_X_BS
    m.b[end] += 1e-6
    kernel.settle(m.ba, m.pa)
    k_c = cfg.drivetrain.k_c
    assert m.b[L.B_F_CABLE] == pytest.approx(k_c * 1e-6, rel=1e-3), (
        f"slack: a 1 um pull gives {m.b[L.B_F_CABLE]:.4g} N, a taut cable {k_c * 1e-6:.4g} N"
    )


def test_a_reset_with_cable_slack_pulls_only_after_the_carriage_has_taken_it_up():
    """sim.cable_slack: the carriage starts that far behind the taut point (the thesis' (3.24) as printed leaves
    r_p phi0/2 = 14.0 mm): no force until the carriage has moved the slack, then k_c per metre beyond it."""
    slack = 0.014
    m = SimMachine(C.load(overrides={"sim": {"cable_slack": slack}}))
    k_c = m.cfg.drivetrain.k_c
    for pulled, want in ((0.0, 0.0), (slack - 1e-5, 0.0), (slack + 1e-5, k_c * 1e-5)):
        m.b[L.B_X_BS] = pulled
        kernel.settle(m.ba, m.pa)
        assert m.b[L.B_F_CABLE] == pytest.approx(want, rel=1e-3, abs=1e-9), (pulled, m.b[L.B_F_CABLE])
    ideal = SimMachine(C.load(overrides={"sim": {"cable_slack": slack, "drivetrain": "ideal_torque"}}))
    assert ideal.b[L.B_X_BS] == pytest.approx(0.0, abs=1e-9)  # no cable to be slack: its end reads 0 at rest
    with pytest.raises(C.ConfigError, match="cable_slack"):
        C.load(overrides={"sim": {"cable_slack": -0.001}})


def test_series_elastic_layout_spring_carries_the_cable_force():
    """Series-elastic layout (thesis 4.3): at steady state the spring deflection is F_cable / k_sea."""
    cfg = C.load(overrides={"drivetrain": {"layout": "series_elastic"}})
    m = SimMachine(cfg)
    m.command(4.0, True)
    _run(m, 3000)
    f_sea = m.b[L.B_F_SEA]
    assert m.b[L.B_F_CABLE] > 50
    assert f_sea == pytest.approx(m.b[L.B_F_CABLE], rel=0.02), f"F_sea {f_sea:.1f} N, F_cable {m.b[L.B_F_CABLE]:.1f} N"
    defl = m.b[L.B_X_BS] - m.b[L.B_X_C2]
    assert defl == pytest.approx(f_sea / cfg.drivetrain.k_sea, rel=1e-9)
    # the second carriage's pot shows x_c2
    u_expect = cfg.sim.sensors.pot_c2_u_zero + m.b[L.B_X_C2] / cfg.sim.sensors.pot_c2_m_per_v
    assert m.sample.u_pot_c2 == pytest.approx(u_expect, abs=0.01)


def test_ground_height_step_moves_the_rest_of_the_foot():
    m = SimMachine(_cfg(drivetrain="ideal_torque"))
    m.command(0.0, True)
    m.inject("ground_height", 0.02)
    _run(m, 2000)
    assert m.b[L.B_X_F] == pytest.approx(0.02 - 0.002837, abs=1e-4)


def test_the_ideal_torque_rung_reports_no_carriage_behind_its_zero():
    """sim.drivetrain ideal_torque has no carriage; it reports the cable end at the pulley's take-up. A landing that
    folds the leg past its rest pose (into the hip stop) paid it out below zero: the rig's carriage range check
    faulted the rung's `hopperd sim` after 3 s (x_bs = -0.00503 m). A slack cable leaves the end at zero."""
    cfg = _cfg(drivetrain="ideal_torque")
    m = SimMachine(cfg)
    x_h0 = m.b[L.B_X_H]
    m.reset(v_h=-1.0)  # the hip lands on its stop at 1 m/s
    lowest, x_bs = [], []
    _run(m, 50, lambda m: (lowest.append(m.b[L.B_X_H]), x_bs.append(m.b[L.B_X_BS])))
    assert min(lowest) < x_h0 - 1e-4  # folded past the rest pose
    assert min(x_bs) == 0.0 and min(x_bs) >= cfg.safety.x_bs_min
