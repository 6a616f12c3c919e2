"""Layout of the two records the compiled plant works on: the buffer `b` (state, command, truth, sample) and the
parameters `p`.

Both are one-element numpy structured arrays of 8-byte fields (float64; the buffer's integer
sample fields INT_B_FIELDS are int64). The kernel takes the arrays
and works on their single record (`b[0].x_h`, `p[0].k_c`): records are passed by reference
without reference counting, which keeps a substep at tens of nanoseconds (array arguments
to branchy helpers cost atomic refcount operations on every call). The Python side reads and
writes the same memory as a flat float64 view through the B_* / P_* field indices below.
The order of SAMPLE_FIELDS / TRUE_FIELDS is also the shared-memory layout of `sim_backend.devices.wallclock_device`.
"""

from __future__ import annotations

from typing import cast

import numpy as np

B_NAMES = (
    # plant state
    "x_h",
    "x_f",
    "v_h",
    "v_f",
    "x_bs",
    "v_bs",
    "x_c2",
    "v_c2",
    "i_act",
    # generator state (a 64-bit splitmix state kept exactly as two 32-bit halves)
    "rng_hi",
    "rng_lo",
    "spare_n",
    "has_spare",
    # sensor state: impact spike samples left, last contact flags
    "spike_left",
    "prev_ground",
    "prev_knee",
    # command (zero-order hold over the tick)
    "i_set",
    "enable",
    # true plant quantities at the end of the last tick
    "tau",
    "f_cable",
    "f_grf",
    "phi",
    "psi",
    "psi_dot",
    "f_ks",
    "f_hs",
    "a_h",
    "f_sea",
    # the published sample, contiguous and in hal.types.Sample slot order (seq, t_dev, ..., status)
    # so that SimMachine fills the Sample from one unpack of this block
    "seq",
    "t",
    "u_pot",
    "u_lc_dt",
    "u_lc_grf",
    "u_imon",
    "ready",
    "acc_x",
    "acc_y",
    "acc_z",
    "gyr_x",
    "gyr_y",
    "gyr_z",
    "u_pot_c2",
    "enc_m",
    "status",
    # integrator state: the previous step's accelerations (velocity synchronisation, plant.advance_multirate)
    "a_h_prev",
    "a_f_prev",
    "a_bs_prev",
    "a_c2_prev",
)
# The published block: B_NAMES[SAMPLE_BLOCK_START : SAMPLE_BLOCK_START + len(SAMPLE_BLOCK)]
SAMPLE_BLOCK = (
    "seq",
    "t",
    "u_pot",
    "u_lc_dt",
    "u_lc_grf",
    "u_imon",
    "ready",
    "acc_x",
    "acc_y",
    "acc_z",
    "gyr_x",
    "gyr_y",
    "gyr_z",
    "u_pot_c2",
    "enc_m",
    "status",
)
SAMPLE_BLOCK_START = B_NAMES.index("seq")
assert B_NAMES[SAMPLE_BLOCK_START : SAMPLE_BLOCK_START + len(SAMPLE_BLOCK)] == SAMPLE_BLOCK

_STRIBECK = ("fs", "fc", "fv", "vs", "delta")
P_NAMES = (
    # leg (2.1): constant parts of the mass matrix, G(L) coefficients, weights
    "l1",
    "m11",
    "m22",
    "m12",
    "g_a",
    "theta_cm",
    "w_h",
    "w_f",
    "g",
    # stops and ground (2.2)
    "l_max",
    "x_hs",
    "x_f_max",
    "l_min",
    "ground_model",
    "h_g",
    "a_g",
    "b_g",
    "k_g",
    "d_g",
    "d_hs",
    "k_ks",
    "d_ks",
    "d_knee",
    "k_stop",
    "d_stop",
    "foot_clamp",
    # friction (2.3): on/off, sign gain, Stribeck blocks, screw model
    "fr_on",
    "tanh_gain",
    *(f"{place}_{k}" for place in ("hip", "foot", "dt", "screw") for k in _STRIBECK),
    "screw_model",
    "k_bsv",
    "brake_tanh",
    "brake_exp",
    # drive-train and cable (2.4)
    "dt_mode",
    "layout",
    "k_ideal",
    "r_p",
    "eta_c",
    "k_c",
    "psi0",
    "slack0",
    "k_force",
    "eta_f",
    "eta_b",
    "eta_dir",
    "m_dt",
    "d_dt",
    "x_bs_max",
    "k_sea",
    "m_sea",
    "n_gear",
    # ESCON (2.5)
    "k_e",
    "r_m",
    "u_sup",
    "i_sup_max",
    "esc_alpha",
    "ripple_a",
    "ripple_w",
    "sag",
    "fault",
    # numerics (2.6)
    "h",
    "n_sub",
    "dt_tick",
    "n_dt",
    "scheme",
    # hal.types STATUS_* codes the kernel publishes
    "status_ok",
    "status_fault",
    # sensors (3)
    "pot_u0",
    "pot_mpv",
    "pot_umin",
    "pot_umax",
    "pot_levels",
    "lc_dt_k",
    "lc_dt_u0",
    "lc_preload",
    "lc_grf_k",
    "lc_grf_u0",
    "imon_apv",
    "imon_u0",
    "imon_umin",
    "imon_umax",
    "imon_levels",
    "acc_lsb",
    "gyr_lsb",
    "n_pot",
    "n_lc",
    "n_imon",
    "n_acc",
    "n_gyr",
    "gyr_bias",
    "spike_prob",
    "spike_g",
    "spike_dps",
    "spike_ticks",
    "spike_storm",
    "enc_cpr",
    "potc2_u0",
    "potc2_mpv",
)

# Integer-valued sample fields are int64 in the record, so that the Sample fill gets Python ints
# from one unpack (no per-field int() conversions); all other fields are float64.
INT_B_FIELDS = frozenset(("seq", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "enc_m", "status"))
B_DTYPE = np.dtype([(n, np.int64 if n in INT_B_FIELDS else np.float64) for n in B_NAMES])
# struct format of SAMPLE_BLOCK (little-endian, as numpy lays out the record on every supported host)
SAMPLE_BLOCK_FORMAT = "<" + "".join("q" if n in INT_B_FIELDS else "d" for n in SAMPLE_BLOCK)
P_DTYPE = np.dtype([(n, np.float64) for n in P_NAMES])

# Flat indices for the Python side: B_X_H, P_K_C, ...
globals().update({f"B_{n.upper()}": i for i, n in enumerate(B_NAMES)})
globals().update({f"P_{n.upper()}": i for i, n in enumerate(P_NAMES)})


def __getattr__(name: str) -> int:
    """Only reached for a name the two lines above did not make; typed so the checker knows every B_*/P_* is an int."""
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def new_buffer() -> np.ndarray:
    """A zeroed one-record buffer array (a recarray, so the un-jitted reference path has attribute access too)."""
    return np.zeros(1, dtype=B_DTYPE).view(np.recarray)


def new_params() -> np.ndarray:
    """A zeroed one-record parameter array (a recarray, see new_buffer)."""
    return np.zeros(1, dtype=P_DTYPE).view(np.recarray)


def flat(rec_array: np.ndarray) -> np.ndarray:
    """The same memory as a flat float64 array (index it with B_* / P_*; the INT_B_FIELDS of the
    buffer hold int64 bit patterns there: read those through the record, `ba[0]["seq"]`)."""
    return rec_array.view(dtype=np.float64, type=np.ndarray)


def float_items(a: np.ndarray) -> memoryview[float]:
    """`memoryview(a)` of a float64 array: its item access gives and takes plain Python floats, more cheaply than
    numpy's. (`a.data` is that view; numpy's stubs give ndarray the buffer protocol only from Python 3.12, and
    cannot say that the items of this one are floats.)"""
    return cast("memoryview[float]", a.data)


# Integer codes of the model switches.
GROUND_CUBIC, GROUND_LINEAR = 0.0, 1.0
SCREW_STRIBECK, SCREW_BRAKE = 0.0, 1.0
DT_FULL, DT_IDEAL = 0.0, 1.0
LAYOUT_LOAD_CELL, LAYOUT_SEA = 0.0, 1.0
SCHEME_EULER, SCHEME_SYNC = 0.0, 1.0

# --------------------------------------------------------------------------- published records
# hal.types.Sample fields the buffer carries under the same name (seq and t_dev come from seq and t).
SAMPLE_FIELDS = (
    "u_pot",
    "u_lc_dt",
    "u_lc_grf",
    "u_imon",
    "acc_x",
    "acc_y",
    "acc_z",
    "gyr_x",
    "gyr_y",
    "gyr_z",
    "u_pot_c2",
    "enc_m",
)

# The "real machine" quantities exposed to tests and to the trace (buffer field names).
TRUE_FIELDS = (
    "t",
    "x_h",
    "x_f",
    "v_h",
    "v_f",
    "phi",
    "x_bs",
    "v_bs",
    "x_c2",
    "f_cable",
    "f_grf",
    "tau",
    "i_set",
    "i_act",
    "ready",
)
