"""Sensor calibrations against hand values: load cells (3.4, 3.8), pots, current monitor, encoder (3.1), moving average
(3.7); the fit from data is in test_calibrate."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control import calibration as K
from hopperd import config as C

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def cal():
    return C.load().calibration


G = 9.81


def test_load_cell_gain_is_the_one_slope_of_3_4_and_3_8(cal):
    """The slope of (3.4)/(3.8) read as the weights' fit [N/V], hand values; the laws and the fit's inverse are it."""
    lc, lg = cal.load_cell_dt, cal.load_cell_grf
    assert K.load_cell_gain(lc, G) == pytest.approx(382.50684, abs=1e-5)  # (9.81/1000) 1e5 / 2.56466
    assert K.load_cell_gain(lg, G) == pytest.approx(150.67157, abs=1e-5)  # (9.81/1000) 1e5 / 6.51085
    assert K.f_dt_raw(1.0 + lc.u_zero, lc, G) == pytest.approx(K.load_cell_gain(lc, G) - lc.f_preload, rel=1e-15)
    assert K.f_grf(1.0 + lg.u_zero, lg, G) == pytest.approx(K.load_cell_gain(lg, G), rel=1e-15)
    for kg_per_v, off in ((1.3, -0.2), (39.0, -1.3)):  # the fit's u_zero and k_den are the inverse of the line
        for law, from_fit in ((lc, K.lc_dt_from_fit), (lg, K.lc_grf_from_fit)):
            fitted = from_fit(kg_per_v, off, law)
            assert K.load_cell_gain(fitted, G) == pytest.approx(G * kg_per_v, rel=1e-12)
            assert fitted.u_zero == pytest.approx(-off / kg_per_v, rel=1e-12) and fitted.k_scale == law.k_scale


@pytest.mark.parametrize(
    "u, force",
    [(0.0332223, -200.0), (0.5, -21.4543356), (1.0, 169.7990859), (5.0, 1699.8264580)],
)
def test_f_dt_3_4_hand_values(cal, u, force):
    """(3.4) as the fit: F = (g/1000)((U - 0.0332223)/2.56466) 1e5 - 200 N = 382.50684 N/V (U - 33.2 mV) - 200 N."""
    assert K.f_dt(u, cal.load_cell_dt, G) == pytest.approx(force, abs=1e-6)


def test_f_dt_tare_offset_and_inverse(cal):
    lc = cal.load_cell_dt
    assert K.f_dt(1.0, lc, G, offset=10.0) == pytest.approx(159.7990859, abs=1e-6)
    for f in (-50.0, 0.0, 391.0, 1200.0):
        assert K.f_dt(K.f_dt_volts(f, lc, G, 3.0), lc, G, 3.0) == pytest.approx(f)


def test_load_cell_voltages_fit_the_0_5_v_inputs(cal):
    """Read as printed, (3.4) needed -15.7 V for 0 N and -46.5 V for 391 N, outside the 0-5 V the thesis gives
    for these signals (after 3.9). Read as the fit: the pre-loaded cell at rest reads 0.556 V, 0-5 V spans
    -213 ... +1700 N of F_dt; the GRF cell spans 0 ... 750 N."""
    lc, lg = cal.load_cell_dt, cal.load_cell_grf
    assert K.f_dt_volts(0.0, lc, G) == pytest.approx(0.5561, abs=1e-4)
    assert K.f_dt_volts(391.0, lc, G) == pytest.approx(1.5783, abs=1e-4)
    assert K.f_dt_volts(-lc.f_preload, lc, G) == lc.u_zero  # the free cell: its zero
    assert K.f_grf_volts(0.0, lg, G) == lg.u_zero and 0.0 < lg.u_zero < 5.0
    assert K.f_dt(5.0, lc, G) == pytest.approx(1699.83, abs=0.01) and K.f_grf(5.0, lg, G) == pytest.approx(
        750.12, abs=0.01
    )


@pytest.mark.parametrize("u, force", [(0.0215042, 0.0), (0.1, 11.8270855), (1.0, 147.4314997), (5.0, 750.1177849)])
def test_f_grf_3_8_hand_values(cal, u, force):
    """(3.8) as the fit: F = (g/1000)((U - 0.0215042)/6.51085) 1e5 = 150.67157 N/V (U - 21.5 mV), no pre-load."""
    assert K.f_grf(u, cal.load_cell_grf, G) == pytest.approx(force, abs=1e-6)
    assert K.f_grf_volts(force, cal.load_cell_grf, G) == pytest.approx(u, abs=1e-6)


def test_pot_and_current_monitor_linear(cal):
    # pot: u_zero 0.5 V, 0.05 m/V
    assert K.pot_position(0.5, cal.pot) == 0.0
    assert K.pot_position(2.5, cal.pot) == pytest.approx(0.1)
    assert K.pot_position(2.5, cal.pot, offset=0.01) == pytest.approx(0.09)
    assert K.pot_volts(0.1, cal.pot) == pytest.approx(2.5)
    # ESCON monitor: 3.75 A/V, 0 V offset -> +-4 V = +-15 A
    assert K.current(4.0, cal.current_monitor) == pytest.approx(15.0)
    assert K.current(-1.2, cal.current_monitor) == pytest.approx(-4.5)
    assert K.current_volts(10.5, cal.current_monitor) == pytest.approx(2.8)


def test_encoder_to_screw_position_3_1(cal):
    dt = C.load().drivetrain
    # one motor revolution = 2 pi rad -> x_bs = 2 pi / (i_T i_bs) = p_bs / i_T = 0.02 / 15.1667 m
    n = cal.encoder.counts_per_rev
    assert K.x_bs_from_counts(n, cal.encoder, dt) == pytest.approx(0.02 / (91 / 6))
    assert K.x_bs_from_counts(0, cal.encoder, dt, offset=-0.01) == pytest.approx(0.01)


def test_moving_average_matches_naive_and_is_exact_over_a_long_run():
    rnd = random.Random(1)
    ma = K.MovingAverage(20)
    xs = []
    for k in range(5000):
        x = rnd.uniform(-500, 500) + (1e6 if k == 100 else 0.0)  # one huge value must leave no residue
        xs.append(x)
        m = ma.push(x)
        window = xs[-20:]
        assert m == pytest.approx(sum(window) / len(window), rel=1e-9, abs=1e-9)


def test_moving_average_partial_window_and_nan_refused():
    ma = K.MovingAverage(4)
    assert ma.push(2.0) == 2.0
    assert ma.push(4.0) == 3.0
    assert ma.push(math.nan) == 3.0  # refused, mean unchanged
    assert ma.push(math.inf) == 3.0
    assert ma.push(6.0) == pytest.approx(4.0)
    assert ma.push(8.0) == pytest.approx(5.0)
    assert ma.push(10.0) == pytest.approx(7.0)
    with pytest.raises(ValueError):
        K.MovingAverage(0)


@settings(max_examples=40, deadline=None)
@given(
    slope=st.floats(-200, -1),
    intercept=st.floats(1100, 1200),
    us=st.lists(st.integers(-50, 50), min_size=3, max_size=12, unique=True),
)
def test_fit_calibration_recovers_an_exact_line(slope, intercept, us):
    volts = [u / 10 for u in us]
    masses = [slope * u + intercept for u in volts]
    fit = K.fit_calibration(masses, volts, rms_max=1e-6, worst_max=1e-6, unit="kg")
    assert fit.per_v == pytest.approx(slope, rel=1e-6)
    assert fit.offset == pytest.approx(intercept, rel=1e-9)
    assert fit.linear_from is None and fit.n_used == len(us) and fit.rms < 1e-6


@settings(max_examples=400, deadline=None)
@given(
    st.lists(
        st.one_of(
            st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6),
            st.sampled_from([0.0, -0.0, 1e-16, -1e-16, 0.1, 1e100, -1e100, 2.0**-1074]),
        ),
        min_size=0,
        max_size=40,
    )
)
def test_fsum_exact_is_math_fsum(xs):
    """The moving average's rebuild (3.7) sums like math.fsum, bit for bit, so the loop's F_dt is what it was."""
    got = K.fsum_exact(xs, len(xs), [0.0] * max(1, len(xs)))
    want = math.fsum(xs)
    assert got == want and math.copysign(1.0, got) == math.copysign(1.0, want) or (got == 0.0 == want), (got, want)
