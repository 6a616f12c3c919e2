"""Sensor calibrations: raw volts and counts to SI (3.1, 3.4, 3.7, 3.8), their inverses, the O(1) moving average and the
fit from data.

Every function is pure and takes its parameter struct; offsets from a tare are explicit
arguments. The inverses (`*_volts`) are what a sensor model must produce so that the forward
calibration returns the physical value; the benchmark and the tests use them. A calibration
from measured pairs (`fit_calibration`) finds the non-linear low range in the data, fits the
rest and checks it; `*_from_fit` puts the line into the form of the laws above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import msgspec

from control.params import CurrentMonitor, DriveTrain, Encoder, LoadCellDt, LoadCellGrf, Potentiometer
from control.tick import tick_function


# --------------------------------------------------------------------------- potentiometers
@tick_function
def linear_position(u: float, u_zero: float, m_per_v: float, offset: float) -> float:
    """Linear potentiometer: x = (u - u_zero) m_per_v - offset [m] (foot pot: x_f; SEA pot: x_c2)."""
    return (u - u_zero) * m_per_v - offset


def pot_position(u: float, p: Potentiometer, offset: float = 0.0) -> float:
    """`linear_position` with a potentiometer's calibration."""
    return linear_position(u, p.u_zero, p.m_per_v, offset)


def pot_volts(x: float, p: Potentiometer, offset: float = 0.0) -> float:
    """Inverse of `pot_position`: the voltage that reads as position x [V]."""
    return (x + offset) / p.m_per_v + p.u_zero


# --------------------------------------------------------------------------- load cells
# (3.4) and (3.8) are printed as F = (g/1000)(-(0.0332223/2.56466) 10^5 U_Sout) - F_pl (and 0.0215042/6.51085).
# Their constants are those of the weights' line fit U = p1 m + p2 (U [V] at the amplifier, m [g]) turned round,
# m = (U - p2)/p1 = (U - 0.0332223)/2.56466 10^5. Read as printed the slope is -12.7 N/V and 0 N needs -15.7 V,
# outside the 0-5 V the thesis gives for these signals (after 3.9); read as the fit the law rises with the load,
# the pre-loaded cell reads 0.56 V, and p1 is 0.256 mV/kg at the sensor: at the rated 100 kg and the 10 V
# excitation 2.56 mV/V (the ground cell, rated 30 kg: 1.95 mV/V), a strain-gauge cell's rated output.
def load_cell_gain(lc: LoadCellDt | LoadCellGrf, g: float) -> float:
    """Slope of the load-cell laws (3.4) and (3.8) as fits [N/V]: (g/1000) k_scale / k_den (1/p1 in N per V).

    The one definition: the calibrations below, their inverses, the simulator's sensor model
    (sim_backend.physics.pack) and the fit (`lc_dt_from_fit`, its inverse) all use it.
    """
    return (g / 1000.0) * lc.k_scale / lc.k_den


@tick_function
def load_cell_force(u: float, gain: float, u_zero: float, preload: float, offset: float) -> float:
    """A load cell's force, (gain (U - u_zero) - F_pl) - offset [N]: (3.4) with the drive-train cell's preload,
    (3.8) with none; gain from `load_cell_gain`."""
    return (gain * (u - u_zero) - preload) - offset


def f_dt_raw(u: float, lc: LoadCellDt, g: float) -> float:
    """Drive-train load cell (3.4): F = `load_cell_gain` (U - u_zero) - F_pl [N], before tare and averaging."""
    return load_cell_force(u, load_cell_gain(lc, g), lc.u_zero, lc.f_preload, 0.0)


def f_dt(u: float, lc: LoadCellDt, g: float, offset: float = 0.0) -> float:
    """(3.4) minus the tare offset [N] (one sample; `MovingAverage` gives (3.7))."""
    return load_cell_force(u, load_cell_gain(lc, g), lc.u_zero, lc.f_preload, offset)


def f_dt_volts(force: float, lc: LoadCellDt, g: float, offset: float = 0.0) -> float:
    """Inverse of (3.4): the amplifier voltage U at which `f_dt` reads `force` [V]."""
    return lc.u_zero + (force + offset + lc.f_preload) / load_cell_gain(lc, g)


def amp_volts(u_sensor: float, lc: LoadCellDt | LoadCellGrf) -> float:
    """The amplifier's output for a sensor voltage (3.9): U_a = K (U_e2 - U_e1) [V]."""
    return lc.amp_gain * u_sensor


def f_grf(u: float, lc: LoadCellGrf, g: float, offset: float = 0.0) -> float:
    """Ground-reaction load cell (3.8): F_GRF = `load_cell_gain` (U - u_zero) - offset [N]."""
    return load_cell_force(u, load_cell_gain(lc, g), lc.u_zero, 0.0, offset)


def f_grf_volts(force: float, lc: LoadCellGrf, g: float, offset: float = 0.0) -> float:
    """Inverse of (3.8) [V]."""
    return lc.u_zero + (force + offset) / load_cell_gain(lc, g)


# --------------------------------------------------------------------------- current monitor, encoder
@tick_function
def monitor_current(u: float, u_offset: float, a_per_v: float) -> float:
    """ESCON analog monitor: i_meas = (u - u_offset) a_per_v [A]."""
    return (u - u_offset) * a_per_v


def current(u: float, cm: CurrentMonitor) -> float:
    """`monitor_current` with the current monitor's calibration."""
    return monitor_current(u, cm.u_offset, cm.a_per_v)


def current_volts(i: float, cm: CurrentMonitor) -> float:
    """Inverse of `current` [V]."""
    return i / cm.a_per_v + cm.u_offset


def m_per_count(enc: Encoder, dt: DriveTrain) -> float:
    """Screw-nut travel per encoder count [m]: phi_M = 2 pi n / counts_per_rev, x_bs = phi_M / (i_T i_bs) (3.1)."""
    return 2.0 * math.pi / enc.counts_per_rev / (dt.i_t * dt.i_bs)


@tick_function
def counts_position(counts: float, m_per_count: float, offset: float) -> float:
    """Ball-screw carriage (first carriage, screw nut) position from the motor encoder (3.1) [m]."""
    return counts * m_per_count - offset


def x_bs_from_counts(counts: float, enc: Encoder, dt: DriveTrain, offset: float = 0.0) -> float:
    """`counts_position` with the encoder's and drive-train's constants (3.1) [m]."""
    return counts_position(counts, m_per_count(enc, dt), offset)


# --------------------------------------------------------------------------- averaging (3.7)
class MovingAverage:
    """O(1) moving average over `window` samples (3.7); non-finite inputs are refused, not summed.

    The running sum is rebuilt from the ring once per window so rounding cannot drift. Until
    the window is full the mean is over the samples seen so far.
    """

    __slots__ = ("window", "buf", "partials", "idx", "count", "total", "mean")

    def __init__(self, window: int):
        if window < 1:
            raise ValueError(f"moving-average window must be >= 1, got {window}")
        self.window = window
        self.buf = [0.0] * window
        self.partials = [0.0] * window  # fsum_exact's scratch
        self.reset()

    def reset(self) -> None:
        self.idx = 0
        self.count = 0
        self.total = 0.0
        self.mean = 0.0
        buf = self.buf
        for k in range(self.window):
            buf[k] = 0.0

    def push(self, x: float) -> float:
        """Add one sample and return the mean (`ma_push`)."""
        return ma_push(self, x)


@tick_function
def ma_push(ma, x: float) -> float:
    """Add one sample to the moving average `ma` and return the mean; a NaN/inf sample is dropped (the caller
    faults on it)."""
    if not (-1e300 < x < 1e300):
        return ma.mean
    idx = ma.idx
    ma.total += x - ma.buf[idx]
    ma.buf[idx] = x
    idx += 1
    if idx == ma.window:
        idx = 0
        ma.total = fsum_window(ma.buf, ma.window, ma.partials)  # once per window: O(1) amortised, no drift
    ma.idx = idx
    if ma.count < ma.window:
        ma.count += 1
    ma.mean = ma.total / ma.count
    return ma.mean


def fsum_window(xs, n: int, partials) -> float:
    """The correctly rounded sum of xs[0:n]: math.fsum in CPython (C, 0.6 us for 20 samples); compiled, numba has no
    fsum and sim_backend.physics.control_kernel overloads this with `fsum_exact`, which gives the same bits."""
    return math.fsum(xs[:n])


@tick_function
def fsum_exact(xs, n: int, partials) -> float:
    """The correctly rounded sum of the finite xs[0:n], as `math.fsum` gives it (numba has no fsum): Shewchuk's
    partials and the half-even correction, step for step CPython's math_fsum (Modules/mathmodule.c); `partials` is
    scratch of length >= n."""
    m = 0
    for k in range(n):
        x = xs[k]
        i = 0
        for j in range(m):
            y = partials[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                partials[i] = lo
                i += 1
            x = hi
        m = i
        if x != 0.0:
            partials[m] = x
            m += 1
    hi = 0.0
    lo = 0.0
    if m > 0:
        m -= 1
        hi = partials[m]
        while m > 0:
            x = hi
            m -= 1
            y = partials[m]
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                break
        if m > 0 and ((lo < 0.0 and partials[m - 1] < 0.0) or (lo > 0.0 and partials[m - 1] > 0.0)):
            y = lo * 2.0
            x = hi + y
            if y == x - hi:
                hi = x
    return hi


# --------------------------------------------------------------------------- fitting a calibration to data
class CalibrationError(ValueError):
    """Calibration data that give no trustworthy linear calibration; the message says why, in numbers.

    `index`: the input position of the pair the message is about (None: the data set as a whole).
    """

    def __init__(self, message: str, index: int | None = None):
        super().__init__(message)
        self.index = index


class SensorFit(NamedTuple):
    """The sensor line q = per_v u + offset, fitted to the linear part of (q, u) calibration pairs.

    q is the quantity the pairs were taken at (a load in kg, a position in m), u the voltage. The
    pairs below `linear_from` are the non-linear low range (a dead zone) the fit found in the data
    and left out; `linear_from` is None when it found none.
    """

    per_v: float  # [q/V] slope
    offset: float  # [q] q read at u = 0
    rms: float  # [q] rms residual of the pairs used
    worst: float  # [q] largest |residual| of the pairs used
    worst_index: int  # input position of that pair
    linear_from: float | None  # [q] lowest q used, when a low range was left out
    n_used: int
    n_total: int

    def value(self, u: float) -> float:
        """q read at voltage u."""
        return self.per_v * u + self.offset


MIN_PAIRS = 3  # a line and one pair to check it
OFF_LINE_SIGMAS = 4.0  # a left-out low range holds a pair at least this many residual rms off the line
ON_LINE_SIGMAS = 3.0  # a pair just below the breakpoint within this many residual rms joins the linear part


def _line(qs: Sequence[float], us: Sequence[float]) -> tuple[float, float]:
    """Least-squares line u = a q + b (q exact, the noise in u) -> (a, b); sums centred and exactly rounded."""
    n = len(qs)
    mq = math.fsum(qs) / n
    mu = math.fsum(us) / n
    sqq = math.fsum((q - mq) ** 2 for q in qs)
    if not sqq > 0.0:
        raise CalibrationError(f"every pair of the linear part is at {qs[0]:g}: the slope is undefined")
    a = math.fsum((q - mq) * (u - mu) for q, u in zip(qs, us, strict=False)) / sqq
    return a, mu - a * mq


def _running_sse(qs: Sequence[float], us: Sequence[float], tiny: float) -> list[float]:
    """SSE in u of the least-squares line through the first j pairs, for j = 0..n (one pass of running sums)."""
    out = [0.0]
    s1 = sq = su = sqq = suu = squ = 0.0
    for q, u in zip(qs, us, strict=False):
        s1 += 1.0
        sq += q
        su += u
        sqq += q * q
        suu += u * u
        squ += q * u
        vqq = sqq - sq * sq / s1
        vuu = suu - su * su / s1
        vqu = squ - sq * su / s1
        out.append(max(vuu - vqu * vqu / vqq if vqq > tiny else vuu, 0.0))
    return out


def linear_start(qs: Sequence[float], us: Sequence[float]) -> int:
    """Where the linear part of pairs sorted by q begins: the number of low pairs to leave out (0: none).

    A two-segment fit: for each candidate breakpoint k the low pairs [0, k) and the rest [k, n)
    get a line each, and the k with the least total squared residual is the candidate. It is taken
    only if the data call for it twice over: the two segments beat one line by the Bayesian
    information criterion (5 parameters against 2), and a left-out pair lies more than
    OFF_LINE_SIGMAS residual rms off the line of the linear part (noise alone does neither).
    Pairs just below it that lie on the line (within ON_LINE_SIGMAS) are taken back: a pair at
    the breakpoint fits both segments. The linear part keeps at least half of the pairs; a dead
    zone wider than that is not a dead zone but a non-linear cell, which the residual check
    then refuses.
    """
    n = len(qs)
    n_min = max(MIN_PAIRS, (n + 1) // 2)
    if n - n_min < 1:
        return 0
    mq = math.fsum(qs) / n
    mu = math.fsum(us) / n
    cq = [q - mq for q in qs]
    cu = [u - mu for u in us]
    tiny = 1e-12 * math.fsum(q * q for q in cq)
    low = _running_sse(cq, cu, tiny)  # low[k]: pairs [0, k)
    high = _running_sse(cq[::-1], cu[::-1], tiny)  # high[n - k]: pairs [k, n)
    ks = [k for k in range(1, n - n_min + 1) if qs[k] < qs[-1]]  # the linear part needs two loads
    if not ks:
        return 0
    k_best = min(ks, key=lambda k: low[k] + high[n - k])
    floor = n * (1e-6 * (max(us) - min(us))) ** 2  # 1 ppm of the span: below any real noise, above rounding
    bic_one = n * math.log(max(high[n], floor) / n) + 2 * math.log(n)
    bic_two = n * math.log(max(low[k_best] + high[n - k_best], floor) / n) + 5 * math.log(n)
    if bic_two >= bic_one:
        return 0
    a, b = _line(qs[k_best:], us[k_best:])
    sigma = max(math.sqrt(high[n - k_best] / (n - k_best)), math.sqrt(floor / n))
    if not max(abs(us[j] - (a * qs[j] + b)) for j in range(k_best)) > OFF_LINE_SIGMAS * sigma:
        return 0
    # a pair at the breakpoint fits both segments: it belongs to the line if it lies on it
    k = k_best
    while k > 0 and abs(us[k - 1] - (a * qs[k - 1] + b)) <= ON_LINE_SIGMAS * sigma:
        k -= 1
    return k


def fit_calibration(
    qs: Sequence[float], us: Sequence[float], *, rms_max: float, worst_max: float, unit: str
) -> SensorFit:
    """Fit a sensor's calibration line to (q, u) pairs: find the non-linear low range, fit the rest, check it.

    The low range comes from the data (`linear_start`); the line of the remaining pairs is fitted
    as u = a q + b (the quantities are the exact ones, the voltage carries the noise) and returned
    as q = u/a - b/a. Refused (CalibrationError, naming the figures) when the rms or the largest
    residual of the pairs used exceeds `rms_max` or `worst_max` [unit], as well as for fewer than
    MIN_PAIRS pairs, mismatched lengths, non-finite values, a single q or a voltage that does not
    change with q.
    """
    n = len(qs)
    if len(us) != n:
        raise CalibrationError(f"{n} {unit} values but {len(us)} voltages")
    for j, (q, u) in enumerate(zip(qs, us, strict=False)):
        if not (math.isfinite(q) and math.isfinite(u)):
            raise CalibrationError(f"non-finite calibration pair ({q!r} {unit}, {u!r} V)", j)
    if n < MIN_PAIRS:
        raise CalibrationError(f"{n} calibration pair(s); a line that can be checked needs at least {MIN_PAIRS}")
    order = sorted(range(n), key=lambda j: qs[j])
    sq = [float(qs[j]) for j in order]
    su = [float(us[j]) for j in order]
    if sq[0] == sq[-1]:
        raise CalibrationError(f"every pair is at {sq[0]:g} {unit}: the slope is undefined")
    k = linear_start(sq, su)
    a, b = _line(sq[k:], su[k:])
    if not abs(a) * (sq[-1] - sq[k]) > 1e-9 * max(1.0, abs(b)):
        raise CalibrationError(f"the voltage does not change with the {unit} value (slope {a:.3g} V/{unit})")
    per_v, offset = 1.0 / a, -b / a
    res = [(abs(sq[i] - (per_v * su[i] + offset)), order[i]) for i in range(k, n)]
    rms = math.sqrt(math.fsum(r * r for r, _ in res) / len(res))
    worst, worst_index = max(res)
    linear_from = sq[k] if k else None
    if rms > rms_max or worst > worst_max:
        where = (
            f"the {n - k} of {n} pairs from {sq[k]:g} {unit} up (the {k} below left out as the non-linear low range)"
            if k
            else f"all {n} pairs (no non-linear low range found)"
        )
        raise CalibrationError(
            f"not linear within the tolerance: rms {rms:.3g} {unit} (allowed {rms_max:g}), worst residual "
            f"{worst:.3g} {unit} at {qs[worst_index]:g} {unit} (allowed {worst_max:g}) over {where}",
            worst_index,
        )
    return SensorFit(per_v, offset, rms, worst, worst_index, linear_from, n - k, n)


# --------------------------------------------------------------------------- a fit in the form of the laws
def _as_law(kg_per_v: float, offset_kg: float, lc, law: str):
    """The fitted line m = kg_per_v U + offset_kg in the form of (3.4)/(3.8): u_zero and k_den (k_scale kept).

    m = (U - u_zero)/k_den k_scale [g] gives u_zero = -offset_kg / kg_per_v and k_den = k_scale / (1000 kg_per_v)."""
    if not kg_per_v > 0.0:
        raise CalibrationError(
            f"the load falls as the amplifier's output rises ({kg_per_v:.6g} kg/V): {law} rises with the load; "
            "the amplifier's inputs U_e1, U_e2 (3.9) are swapped"
        )
    return msgspec.structs.replace(lc, u_zero=-offset_kg / kg_per_v, k_den=lc.k_scale / (1000.0 * kg_per_v))


def lc_dt_from_fit(kg_per_v: float, offset_kg: float, lc: LoadCellDt) -> LoadCellDt:
    """(3.4) holding a fitted line [kg per amplifier volt, kg]: its zero in u_zero, its slope in k_den.

    F_pl stays the configured pre-load: the cell is calibrated free, and the tare at homing removes whatever
    the pre-loaded cable reads at rest.
    """
    return _as_law(kg_per_v, offset_kg, lc, "(3.4)")


def lc_grf_from_fit(kg_per_v: float, offset_kg: float, lc: LoadCellGrf) -> LoadCellGrf:
    """(3.8) holding a fitted line (u_zero, k_den; k_scale kept)."""
    return _as_law(kg_per_v, offset_kg, lc, "(3.8)")


def pot_from_fit(m_per_v: float, offset_m: float, p: Potentiometer) -> Potentiometer:
    """`pot_position` holding a fitted line: x = m_per_v u + offset_m, so u_zero = -offset_m / m_per_v."""
    if not m_per_v > 0.0:
        raise CalibrationError(
            f"the position falls as the voltage rises ({m_per_v:.6g} m/V): swap the potentiometer's supply ends"
        )
    return msgspec.structs.replace(p, m_per_v=m_per_v, u_zero=-offset_m / m_per_v)
