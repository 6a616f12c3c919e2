"""Calibration from data: the dead-zone fit on synthetic pairs, refusals, the config forms of (3.4)/(3.8)/the pot, the
CSV reader, `hopperd calibrate` end to end."""

from __future__ import annotations

import json
import math
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from control import calibration as K
from hopperd import config as C
from hopperd.tools import calibrate as T

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parent.parent
MASSES = [float(m) for m in range(0, 51)]  # 0..50 kg in 1 kg steps
STEP = 1.0
SIGMA_V = 0.0003  # [V] amplifier noise: 12 g at the drive-train cell's 39.0 kg/V
CURVE = 0.006  # [1/kg] a non-linear cell: 3.75 kg off at the ends, about 0.3 kg rms over any half of the range


@pytest.fixture(scope="module")
def cfg():
    return C.load()


def cell_volts(cfg, masses, dead_below=0.0, sigma=SIGMA_V, seed=0, curve=0.0):
    """Voltages of the free drive-train cell (no pre-load) under `masses` [kg]: the shipped (3.4) inverted, an
    amplifier that does not move below `dead_below` [kg], Gaussian noise, and an optional quadratic non-linearity."""
    lc, g = cfg.calibration.load_cell_dt, cfg.testbed.g
    rnd = random.Random(seed)
    out = []
    for m in masses:
        m_eff = max(m, dead_below)
        m_eff += curve * (m_eff - 25.0) ** 2
        out.append(K.f_dt_volts(m_eff * g - lc.f_preload, lc, g) + rnd.gauss(0.0, sigma))
    return out


def true_kg_per_v(cfg):
    return K.load_cell_gain(cfg.calibration.load_cell_dt, cfg.testbed.g) / cfg.testbed.g


def fit(us, masses=MASSES, **kw):
    return K.fit_calibration(masses, us, rms_max=kw.get("rms_max", 0.1), worst_max=kw.get("worst_max", 0.3), unit="kg")


# --------------------------------------------------------------------------- the fit
@pytest.mark.parametrize("dead_below, seed", [(4.3, 1), (4.0, 2), (7.5, 3), (2.6, 4), (12.2, 5)])
def test_dead_zone_and_noise_slope_within_half_a_percent_breakpoint_within_one_point(cfg, dead_below, seed):
    f = fit(cell_volts(cfg, MASSES, dead_below, seed=seed))
    assert abs(f.per_v / true_kg_per_v(cfg) - 1.0) < 0.005, (f.per_v, true_kg_per_v(cfg))
    assert f.linear_from is not None and abs(f.linear_from - dead_below) <= STEP, f.linear_from
    assert f.n_total == len(MASSES) and f.n_used == sum(1 for m in MASSES if m >= f.linear_from)
    assert f.rms < 3 * SIGMA_V * abs(f.per_v)
    lc = cfg.calibration.load_cell_dt  # the line's zero is the cell's: u_zero
    assert -f.offset / f.per_v == pytest.approx(lc.u_zero, abs=0.002)


def test_linear_data_have_no_dead_zone_and_a_single_stuck_low_pair_is_one(cfg):
    for seed in range(20):
        f = fit(cell_volts(cfg, MASSES, 0.0, seed=seed))
        assert f.linear_from is None and f.n_used == len(MASSES), (seed, f)
        assert abs(f.per_v / true_kg_per_v(cfg) - 1.0) < 0.005
    us = cell_volts(cfg, MASSES, 6.0, seed=1)
    f = fit(us[6:] + us[:1], MASSES[6:] + MASSES[:1])  # 0 kg reads as 6 kg, the rest is linear
    assert f.linear_from == 6.0 and f.n_used == 45 and f.n_total == 46


def test_exact_data_recover_the_line_to_rounding(cfg):
    f = fit(cell_volts(cfg, MASSES, 5.0, sigma=0.0))
    assert f.per_v == pytest.approx(true_kg_per_v(cfg), rel=1e-9)
    assert f.linear_from == 5.0 and f.rms < 1e-9


def test_unordered_input_and_repeated_weights(cfg):
    masses = MASSES + MASSES[10:20]
    us = cell_volts(cfg, masses, 3.2, seed=9)
    order = list(range(len(masses)))
    random.Random(0).shuffle(order)
    f = fit([us[j] for j in order], [masses[j] for j in order])
    assert f.linear_from == 4.0 and abs(f.per_v / true_kg_per_v(cfg) - 1.0) < 0.005


def test_a_non_linear_cell_is_refused_with_its_figures(cfg):
    us = cell_volts(cfg, MASSES, 0.0, seed=1, curve=CURVE)
    with pytest.raises(K.CalibrationError) as err:
        fit(us)
    msg = str(err.value)
    assert "not linear within the tolerance" in msg and "rms" in msg and "allowed 0.1" in msg
    assert "worst residual" in msg and "allowed 0.3" in msg
    assert err.value.index is not None
    # a saturating amplifier at the top is refused too, and the worst pair is named
    us = cell_volts(cfg, MASSES, 0.0, seed=2)
    top = us[44]
    us = us[:45] + [top] * 6
    with pytest.raises(K.CalibrationError, match="not linear") as err:
        fit(us)
    assert MASSES[err.value.index] >= 45


@pytest.mark.parametrize(
    "masses, us, word",
    [
        ([1.0, 2.0], [0.1, 0.2], "at least 3"),
        ([1.0, 2.0, 3.0], [0.1, 0.2], "3 kg values but 2 voltages"),
        ([1.0, math.nan, 3.0], [0.1, 0.2, 0.3], "non-finite"),
        ([2.0, 2.0, 2.0], [0.1, 0.2, 0.3], "slope is undefined"),
        ([1.0, 2.0, 3.0], [0.5, 0.5, 0.5], "does not change"),
    ],
)
def test_bad_pairs_are_refused(masses, us, word):
    with pytest.raises(K.CalibrationError, match=word):
        K.fit_calibration(masses, us, rms_max=0.1, worst_max=0.3, unit="kg")


# --------------------------------------------------------------------------- the forms of the laws
def test_fitted_line_maps_back_exactly_through_3_4_3_8_and_the_pot(cfg):
    g = cfg.testbed.g
    us = cell_volts(cfg, MASSES, 4.3, seed=1)
    f = fit(us)
    lc = K.lc_dt_from_fit(f.per_v, f.offset, cfg.calibration.load_cell_dt)
    assert lc.f_preload == cfg.calibration.load_cell_dt.f_preload  # the free cell's line leaves the pre-load as it is
    for u, m in zip(us, MASSES, strict=False):
        assert K.f_dt(u, lc, g) == pytest.approx(g * f.value(u) - lc.f_preload, rel=1e-9, abs=1e-9)
        if m >= f.linear_from:  # the free cell's masses come back
            assert (K.f_dt(u, lc, g) + lc.f_preload) / g == pytest.approx(m, abs=0.05)  # to the noise
    grf = K.lc_grf_from_fit(f.per_v, f.offset, cfg.calibration.load_cell_grf)
    assert K.load_cell_gain(grf, g) == pytest.approx(g * f.per_v, rel=1e-12)
    assert grf.u_zero == pytest.approx(lc.u_zero, rel=1e-12)
    pos = [0.01 * k for k in range(21)]
    volts = [K.pot_volts(x, cfg.calibration.pot) + 0.0001 * math.sin(7 * k) for k, x in enumerate(pos)]
    fp = K.fit_calibration(pos, volts, rms_max=0.0005, worst_max=0.0015, unit="m")
    pot = K.pot_from_fit(fp.per_v, fp.offset, cfg.calibration.pot)
    assert pot.m_per_v == pytest.approx(cfg.calibration.pot.m_per_v, rel=0.005)
    for u in volts:
        assert K.pot_position(u, pot) == pytest.approx(fp.value(u), abs=1e-12)


def test_a_slope_the_law_cannot_hold_is_refused(cfg):
    with pytest.raises(K.CalibrationError, match=r"falls as the amplifier's output rises .*\(3\.4\) rises with"):
        K.lc_dt_from_fit(-39.0, 0.0, cfg.calibration.load_cell_dt)
    with pytest.raises(
        K.CalibrationError, match=r"\(3\.8\) rises with the load.*inputs U_e1, U_e2 \(3\.9\) are swapped"
    ):
        K.lc_grf_from_fit(-15.4, 0.0, cfg.calibration.load_cell_grf)
    with pytest.raises(K.CalibrationError, match="swap the potentiometer"):
        K.pot_from_fit(-0.05, 0.0, cfg.calibration.pot)


def test_the_removed_fixed_floor_is_named_when_an_old_file_has_it():
    over = {"calibration": {"load_cell_dt": {"linear_min_kg": 3.0}}}
    with pytest.raises(C.ConfigError, match="linear_min_kg: removed key: .*hopperd calibrate load-cell.*delete it"):
        C.load(overrides=over)
    from hopperd.config_check import without_removed

    old = C.merge(C.default_dict(), over)
    assert C.from_dict(without_removed(old)) == C.load()
    assert old["calibration"]["load_cell_dt"]["linear_min_kg"] == 3.0  # the input is not changed


# --------------------------------------------------------------------------- the table
def write(tmp_path, text, name="cal.csv", mode="w"):
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return str(p)


def table(masses, us, header="mass_kg,voltage_v"):
    return "\n".join([header] + [f"{m!r},{u!r}" for m, u in zip(masses, us, strict=False)]) + "\n"


def test_reader_takes_comments_blank_lines_and_other_columns(tmp_path):
    p = write(tmp_path, "# technician: A\n\nnote,voltage_v,mass_kg\nzero, -15.7, 0\n\n# half\nx,-20,4.5\ny,-21,5\n")
    qs, us, lines, col = T.read_pairs(p, "mass_kg")
    assert qs == [0.0, 4.5, 5.0] and us == [-15.7, -20.0, -21.0] and lines == [4, 7, 8] and col == "voltage_v"


@pytest.mark.parametrize(
    "text, word",
    [
        ("", "no header line"),
        ("# only a comment\n", "no header line"),
        ("0,-15.7\n1,-16.5\n2,-17.3\n", ":1: expected the header 'mass_kg,voltage_v'"),
        ("mass_kg,volts\n0,1\n", ":1: expected the header"),
        ("mass_kg,voltage_v\n0,-15.7\n1,-16.5\n2,oops\n", ":4: 'oops' in column voltage_v is not a finite number"),
        ("mass_kg,voltage_v\n0,-15.7\nnan,-16.5\n2,-17\n", ":3: 'nan' in column mass_kg"),
        ("mass_kg,voltage_v\n0,-15.7\n1,-16.5,3\n2,-17\n", ":3: 3 column(s) where the header has 2"),
        ("mass_kg,voltage_v\n0,-15.7\n1,-16.5\n", "2 pair(s) after the header; a calibration needs at least 3"),
        (b"mass_kg,voltage_v\n0,-15.7\n1,\xff-16.5\n", ":3: not UTF-8 text"),
    ],
)
def test_reader_errors_name_the_file_and_line(tmp_path, text, word):
    p = write(tmp_path, text)
    with pytest.raises(T.CsvError) as err:
        T.read_pairs(p, "mass_kg")
    assert str(err.value).startswith(p) and word in str(err.value), str(err.value)


def test_reader_missing_file(tmp_path):
    with pytest.raises(T.CsvError, match="No such file"):
        T.read_pairs(str(tmp_path / "nope.csv"), "mass_kg")


# --------------------------------------------------------------------------- the command
def hopperd(*argv):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run(
        [sys.executable, "-m", "hopperd", *argv], capture_output=True, text=True, env=env, timeout=60, cwd=ROOT
    )


def test_cli_load_cell_prints_a_block_that_loads_and_one_json_line(cfg, tmp_path):
    us = cell_volts(cfg, MASSES, 4.3, seed=1)
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(MASSES, us)), "--cell", "dt")
    assert r.returncode == 0, r.stderr
    *block, last = r.stdout.strip().splitlines()
    figures = json.loads(last)
    assert set(figures) >= {"kg_per_v", "offset_kg", "dead_zone_below_kg", "rms_kg", "n_used", "n_total"}
    assert abs(figures["kg_per_v"] / true_kg_per_v(cfg) - 1) < 0.005
    assert abs(figures["dead_zone_below_kg"] - 4.3) <= STEP and figures["n_total"] == 51
    text = "\n".join(block) + "\n"
    assert "calibration:\n  load_cell_dt:\n    u_zero: " in text and "(3.4)" in text
    over = yaml.load(text, Loader=C._Loader)
    new = C.load(overrides=over).calibration.load_cell_dt
    g = cfg.testbed.g
    for u, m in zip(us, MASSES, strict=False):
        if m >= figures["dead_zone_below_kg"]:
            assert (K.f_dt(u, new, g) + new.f_preload) / g == pytest.approx(m, abs=0.05)
    block_file = write(tmp_path, text, "block.yaml")
    r = hopperd("config", "check", block_file)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def test_cli_pot_and_grf(cfg, tmp_path):
    pos = [0.01 * k for k in range(21)]
    volts = [K.pot_volts(x, cfg.calibration.pot_c2) + 0.0002 * math.sin(5 * k) for k, x in enumerate(pos)]
    r = hopperd("calibrate", "pot", write(tmp_path, table(pos, volts, "position_m,voltage_v")), "--pot", "c2")
    assert r.returncode == 0, r.stderr
    figures = json.loads(r.stdout.strip().splitlines()[-1])
    assert figures["m_per_v"] == pytest.approx(0.05, rel=0.005) and figures["u_zero"] == pytest.approx(0.5, abs=0.01)
    assert figures["dead_zone_below_m"] is None and figures["n_used"] == 21 and "rms_m" in figures
    assert "  pot_c2:\n    u_zero: " in r.stdout
    g, lc = cfg.testbed.g, cfg.calibration.load_cell_grf
    masses = [0.5 * k for k in range(41)]
    us = [K.f_grf_volts(m * g, lc, g) + 0.003 * math.cos(3 * k) for k, m in enumerate(masses)]
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(masses, us), "grf.csv"), "--cell", "grf")
    assert r.returncode == 0, r.stderr
    assert "  load_cell_grf:\n" in r.stdout and "f_preload" not in r.stdout
    over = yaml.load("\n".join(r.stdout.strip().splitlines()[:-1]) + "\n", Loader=C._Loader)
    assert C.load(overrides=over).calibration.load_cell_grf.u_zero == pytest.approx(lc.u_zero, abs=0.001)


def _thesis_table(cfg):
    """A table taken the way the thesis' was ("Determining properties of the force sensors"): weights of 0.5 ...
    20 kg on the free cell (no pre-load) against the sensor's mV before the K = 100 amplifier, rising with the
    load, flat below 2 kg; the shipped (3.4), its zero included."""
    lc, g = cfg.calibration.load_cell_dt, cfg.testbed.g
    masses = [0.5 * k for k in range(1, 41)]
    u_amp = [K.f_dt_volts(max(m, 2.0) * g - lc.f_preload, lc, g) for m in masses]
    mv = [1e3 * u / lc.amp_gain + 0.0005 * math.sin(3 * k) for k, u in enumerate(u_amp)]
    return masses, mv


def test_a_table_taken_at_the_sensor_is_accepted_and_names_its_end(cfg, tmp_path):
    """Before: refused, "the load rises with the voltage (...): (3.4) has a negative slope; swap the amplifier
    inputs" (and then, through an inverting chain invented for the sign, F_pl -18 N). Read as the fit it is, (3.4)
    rises with the load: the table gives back the thesis' constants."""
    masses, mv = _thesis_table(cfg)
    assert mv[-1] > mv[10]  # rising with the load, at the sensor
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(masses, mv, "mass_kg,sensor_mv")))
    assert r.returncode == 0, r.stderr
    figures = json.loads(r.stdout.strip().splitlines()[-1])
    assert figures["table_at"] == "sensor" and abs(figures["kg_per_v"] / true_kg_per_v(cfg) - 1) < 0.005
    assert abs(figures["dead_zone_below_kg"] - 2.0) <= 0.5
    assert "taken at the sensor (sensor_mv): amplifier volts = 100 x sensor volts" in r.stdout
    over = yaml.load("\n".join(r.stdout.strip().splitlines()[:-1]) + "\n", Loader=C._Loader)
    assert "f_preload" not in over["calibration"]["load_cell_dt"]
    new = C.load(overrides=over).calibration.load_cell_dt
    assert new.u_zero == pytest.approx(0.0332223, abs=0.001) and new.k_den == pytest.approx(2.56466, rel=0.005)
    assert new.f_preload == cfg.calibration.load_cell_dt.f_preload


def test_the_same_table_at_the_amplifier_gives_the_same_law(cfg, tmp_path):
    """Before: the table at the amplifier's end was refused, its fitted offset making f_preload -18 N (< 0)."""
    lc = cfg.calibration.load_cell_dt
    masses, mv = _thesis_table(cfg)
    volts = [K.amp_volts(u * 1e-3, lc) for u in mv]  # the same table at the amplifier's output
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(masses, volts)))
    assert r.returncode == 0, r.stderr
    figures = json.loads(r.stdout.strip().splitlines()[-1])
    assert figures["table_at"] == "amplifier" and "the pre-load F_pl stays 200 N" in r.stdout
    over = yaml.load("\n".join(r.stdout.strip().splitlines()[:-1]) + "\n", Loader=C._Loader)
    assert C.load(overrides=over).calibration.load_cell_dt.u_zero == pytest.approx(lc.u_zero, abs=0.001)


def test_a_table_falling_with_the_load_is_refused_and_says_why(cfg, tmp_path):
    masses, mv = _thesis_table(cfg)
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(masses, [-u for u in mv], "mass_kg,sensor_mv")))
    assert r.returncode == T.EXIT_REFUSED and "inputs U_e1, U_e2 (3.9) are swapped" in r.stderr, r.stderr


def test_a_slope_far_from_the_configured_one_is_warned_about(cfg, tmp_path):
    masses, mv = _thesis_table(cfg)
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(masses, [u * 1e-3 for u in mv], "mass_kg,sensor_mv")))
    assert r.returncode == 0 and "# warning: the fitted slope is 1e+03 x the configured one" in r.stdout, r.stdout


def test_an_old_file_with_the_printed_reading_is_told_what_replaced_it():
    for key in ("k_num", "amp_sign"):
        over = {"calibration": {"load_cell_dt": {key: 1}}}
        with pytest.raises(C.ConfigError, match=f"{key}: removed key: .*(u_zero|does not invert).*delete it"):
            C.load(overrides=over)


def test_a_table_with_both_voltage_columns_must_say_which_end_it_is(tmp_path):
    p = write(tmp_path, "mass_kg,voltage_v,sensor_mv\n0,1,2\n1,2,3\n2,3,4\n")
    with pytest.raises(T.CsvError, match="two voltage columns: say which end of the chain the table is"):
        T.read_pairs(p, "mass_kg", (T.VOLTAGE, T.SENSOR_MV))


def test_cli_refuses_non_linear_data_and_bad_files(cfg, tmp_path):
    us = cell_volts(cfg, MASSES, 0.0, seed=1, curve=CURVE)
    r = hopperd("calibrate", "load-cell", write(tmp_path, table(MASSES, us)))
    assert r.returncode == T.EXIT_REFUSED and r.stdout == ""
    assert "refused: not linear within the tolerance" in r.stderr and "(line " in r.stderr, r.stderr
    r = hopperd("calibrate", "load-cell", write(tmp_path, "mass_kg,voltage_v\n0,1\n1,x\n", "bad.csv"))
    assert r.returncode == T.EXIT_FILE and "bad.csv:3:" in r.stderr, r.stderr
    r = hopperd("calibrate", "pot", str(tmp_path / "missing.csv"))
    assert r.returncode == T.EXIT_FILE and "missing.csv" in r.stderr, r.stderr


def test_a_recording_of_an_older_hopperd_still_replays_its_configuration(tmp_path):
    """Its config has the removed key and lacks the added ones: replay drops the one and takes defaults for the
    others."""
    import numpy as np

    from hopperd.tools.replay import config_of
    from logs.export import write_trace
    from logs.reader import Recording

    text = re.sub(r"    d_cutoff: [0-9.]+", "    d_cutoff: 40.0", C.dump_yaml()).replace(
        "    amp_gain: 100.0  # [-] differential amplifier gain K (3.9)\n",
        "    amp_gain: 100.0  # [-] differential amplifier gain K (3.9)\n    linear_min_kg: 3.0  # [kg] old\n",
        1,
    )
    text = "\n".join(line for line in text.splitlines() if "force_window" not in line) + "\n"
    assert "linear_min_kg" in text
    path = write_trace({"t": np.arange(3) * 1e-3, "x_h": np.full(3, 0.2)}, tmp_path / "old.mcap", text)
    cfg = config_of(Recording(path))
    assert cfg.controller.pid.d_cutoff == 40.0 and cfg.controller.pid.force_window == 0


def test_a_recording_made_with_the_printed_reading_is_refused_by_replay_with_the_reason(tmp_path):
    """Its raw load-cell voltages follow (3.4) read as printed (k_num, a negative slope through zero), which today's
    law cannot express: replayed under today's u_zero every force would be another, so replay says so instead."""
    import numpy as np

    from hopperd.tools.replay import config_of
    from logs.export import write_trace
    from logs.reader import Recording, RecordingError

    text = C.dump_yaml().replace(
        "    u_zero: 0.0332223", "    k_num: 0.0332223\n    amp_sign: -1\n    u_zero: 0.0332223", 1
    )
    assert "k_num" in text
    path = write_trace({"t": np.arange(3) * 1e-3, "x_h": np.full(3, 0.2)}, tmp_path / "old.mcap", text)
    with pytest.raises(RecordingError, match=r"read as printed \(calibration.load_cell_dt.k_num.*u_zero"):
        config_of(Recording(path))
