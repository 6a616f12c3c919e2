"""One control tick of the simulated machine, compiled: n substeps under a zero-order-held command, then the sensors.

`tick(b, p)` is the only call the Python side makes per millisecond (plus `record` when a
trace is kept): the command is read from b.i_set, b.enable; afterwards b holds the new
state, the true plant quantities and the raw sample of the tick.
"""

from __future__ import annotations

import math

from numba import njit

from sim_backend.physics.energy import energy
from sim_backend.physics.layout import DT_IDEAL, LAYOUT_SEA, SCHEME_EULER
from sim_backend.physics.plant import advance_multirate, forces, leg_geometry, substep, thigh_angle
from sim_backend.physics.sensors import sense

# Columns of a recorded trace row (see `record`); simulate.Trace names them.
TRACE_COLUMNS = ("t", "x_h", "x_f", "v_h", "v_f", "phi", "x_bs", "f_cable", "f_grf", "i_cmd", "i_act", "v_bs")


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def outputs(b, p, a_h):
    """The true plant quantities at the end of a tick (forces re-evaluated at the final state)."""
    _ah, _af, _abs, _ac2, tau, f_cable, f_grf, f_ks, f_hs, f_sea = forces(b, p)
    ll, c, _c2 = leg_geometry(b.x_h, b.x_f, p)
    psi = thigh_angle(ll, p)
    b.tau = tau
    b.f_cable = f_cable
    b.f_grf = f_grf
    b.f_ks = f_ks
    b.f_hs = f_hs
    b.f_sea = f_sea
    b.psi = psi
    b.phi = 2.0 * (0.5 * math.pi - psi)  # (3.2)
    b.psi_dot = -(b.v_h - b.v_f) / (2.0 * c)
    b.a_h = a_h
    b.ready = 1.0 if (b.enable != 0.0 and p.fault == 0.0) else 0.0
    # Ready low while enabled = the drive reports a fault (hal STATUS_DEVICE_FAULT)
    b.status = p.status_fault if (p.fault != 0.0 and b.enable != 0.0) else p.status_ok
    if p.dt_mode == DT_IDEAL:
        # no drive-train: report the cable end where the pulley's take-up puts it; folded past the rest pose (a
        # landing into the hip stop) the pulley would pay the cable out slack, so the end stays at its zero
        s_p = p.r_p * (p.psi0 - psi)
        if s_p < 0.0:
            s_p = 0.0
        b.x_bs = s_p
        b.x_c2 = s_p
        b.v_bs = 0.0
        b.v_c2 = 0.0


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def tick_rec(b, p):
    """Advance one control tick: n_sub substeps of h with the command held (plant.substep or
    plant.advance_multirate, by sim.integrator / sim.drivetrain_substeps), then outputs and sensors.

    Time is seq x dt exactly (no accumulated rounding); the hip acceleration the IMU sees is the
    tick average (v_h(t) - v_h(t - dt)) / dt.
    """
    dt = p.dt_tick
    t0 = b.t
    v_h0 = b.v_h
    if p.scheme == SCHEME_EULER and p.n_dt == 1.0:
        # the plain single-rate scheme (sim.integrator = euler, sim.drivetrain_substeps = 1)
        n = int(p.n_sub)
        h = p.h
        for k in range(n):
            substep(b, p, t0 + k * h)
    else:
        advance_multirate(b, p, t0)
    b.seq += 1
    b.t = b.seq * dt
    outputs(b, p, (b.v_h - v_h0) / dt)
    sense(b, p)


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def record_rec(b, rec, k):
    """Write trace row k (columns TRACE_COLUMNS) from the buffer."""
    rec[k, 0] = b.t
    rec[k, 1] = b.x_h
    rec[k, 2] = b.x_f
    rec[k, 3] = b.v_h
    rec[k, 4] = b.v_f
    rec[k, 5] = b.phi
    rec[k, 6] = b.x_bs
    rec[k, 7] = b.f_cable
    rec[k, 8] = b.f_grf
    rec[k, 9] = b.i_set
    rec[k, 10] = b.i_act
    rec[k, 11] = b.v_bs


# ---------------------------------------------------------------- entry points (one-record arrays)
@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def tick(ba, pa):
    """One control tick on the buffer / parameter arrays (see tick_rec)."""
    tick_rec(ba[0], pa[0])


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def tick_record(ba, pa, rec, k):
    """tick() and record row k in one call (one dispatch per millisecond in `simulate`)."""
    b = ba[0]
    tick_rec(b, pa[0])
    record_rec(b, rec, k)


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def run_commands(ba, pa, rec, enc, i_set, enable, n):
    """n ticks under given commands, compiled (identify's replay of a recording, bench sim's plant alone): tick k
    holds i_set[k], enable[k]; trace row k + 1 and the encoder's counts enc[k + 1] after it."""
    b = ba[0]
    p = pa[0]
    for k in range(n):
        b.i_set = i_set[k]
        b.enable = enable[k]
        tick_rec(b, p)
        record_rec(b, rec, k + 1)
        enc[k + 1] = b.enc_m


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def take_up_cable(ba, pa):
    """Set the cable's rest angle psi0 so the cable is just taut in the present state (no stretch), or slack by
    sim.cable_slack (slack0).

    (3.24) with the stretch x_end - r_p (psi0 - psi) = -slack0: psi0 = psi + (x_end + slack0) / r_p, psi from
    the present leg length and x_end the cable's carriage (the second one in the series-elastic layout).
    """
    b = ba[0]
    p = pa[0]
    x_end = b.x_c2 if p.layout == LAYOUT_SEA else b.x_bs
    slack = p.slack0 if p.dt_mode != DT_IDEAL else 0.0  # the ideal torque source has no cable to be slack
    p.psi0 = thigh_angle(b.x_h - b.x_f, p) + (x_end + slack) / p.r_p


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def settle(ba, pa):
    """Outputs and sensors of the present state without advancing (after a reset)."""
    outputs(ba[0], pa[0], 0.0)
    sense(ba[0], pa[0])


@njit(cache=True, error_model="numpy", fastmath={"contract", "arcp", "nsz"})
def energy_of(ba, pa):
    """energy.energy of the present state [J]."""
    return energy(ba[0], pa[0])
