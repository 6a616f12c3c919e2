"""Configuration: shipped defaults equal PHYSICS.md, lossless YAML round trip, one clear error per problem."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from hopperd import config as C

# The thesis set-up as PHYSICS.md lists it (the specification the defaults must reproduce).
DOCUMENTED = {
    "testbed.l1": 0.25, "testbed.w1": 0.005, "testbed.h1": 0.04, "testbed.rho_al": 2700,
    "testbed.m1": 1.102, "testbed.m3": 0.3, "testbed.m4": 0.297, "testbed.g": 9.81,
    "testbed.phi_max": math.radians(120), "testbed.x_hs": 0.2, "testbed.x_f_max": 0.2, "testbed.l_min": 0.05,
    "drivetrain.r_p": 0.034, "drivetrain.eta_c": 0.9, "drivetrain.k_c": 556650, "drivetrain.k_m": 0.0136,
    "drivetrain.r_m": 0.102, "drivetrain.l_m": 16.3e-6, "drivetrain.k_e": 60 / (700 * 2 * math.pi),
    "drivetrain.theta_m": 3.33e-6, "drivetrain.i_t": 91 / 6, "drivetrain.eta_t": 0.81,
    "drivetrain.theta_t": 1.5e-6, "drivetrain.p_bs": 0.02, "drivetrain.d_bs": 0.02, "drivetrain.l_bs": 0.428,
    "drivetrain.theta_bs": 5.3e-5, "drivetrain.alpha_bs": 0.31, "drivetrain.rho_bs": 0.06,
    "drivetrain.eta_bs": 0.72, "drivetrain.d_m": 5e-5, "drivetrain.u_supply": 24, "drivetrain.i_supply_max": 10.5,
    "controller.i_max": 10.5, "controller.m": 1.0, "controller.l0": 0.5, "controller.x0": 0.2,
    "controller.x_h_plus": 0.45, "controller.x_h_minus": 0.22, "controller.i_m_plus": 1.0,
    "controller.i_m_minus": -2.5, "controller.thermal.i_cont": 5.0, "controller.thermal.i_peak": 15.0,
    "calibration.load_cell_dt.k_num": 0.0332223, "calibration.load_cell_dt.k_den": 2.56466,
    "calibration.load_cell_dt.k_scale": 1e5, "calibration.load_cell_dt.f_preload": 200,
    "calibration.load_cell_dt.window": 20, "calibration.load_cell_dt.amp_gain": 100,
    "calibration.load_cell_grf.k_num": 0.0215042, "calibration.load_cell_grf.k_den": 6.51085,
    "calibration.current_monitor.u_min": -4.0, "calibration.current_monitor.u_max": 4.0,
    "calibration.current_monitor.adc_bits": 12,
    "sim.contacts.a_g": 0.25e9, "sim.contacts.b_g": 3, "sim.contacts.k_g": 1e6, "sim.contacts.d_g": 100,
    "sim.contacts.k_ks": 2e5, "sim.contacts.d_ks": 300, "sim.friction.tanh_gain": 800,
    "sim.friction.hip.f_s": 5, "sim.friction.hip.f_c": 4, "sim.friction.hip.f_v": 5, "sim.friction.hip.v_s": 0.001,
    "sim.friction.foot.f_s": 4.5, "sim.friction.foot.f_c": 3.6, "sim.friction.foot.f_v": 5,
    "sim.friction.drivetrain.f_s": 5, "sim.friction.drivetrain.f_c": 4, "sim.friction.drivetrain.f_v": 5,
    "sim.friction.screw.f_s": 290, "sim.friction.screw.f_c": 29, "sim.friction.screw.f_v": 0,
    "sim.friction.screw.v_s": 0.003, "sim.friction.screw.delta": 1, "sim.friction.k_bsv": 10,
    "sim.friction.brake_tanh": 30, "sim.friction.brake_exp": 80, "sim.escon.tau_i": 0.3e-3,
}


def _get(cfg, dotted):
    obj = cfg
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.fixture(scope="module")
def cfg():
    return C.load()


@pytest.mark.parametrize("key", sorted(DOCUMENTED))
def test_default_equals_documented_value(cfg, key):
    assert _get(cfg, key) == pytest.approx(DOCUMENTED[key], rel=1e-9), key


def test_derived_quantities_match_physics_page(cfg):
    assert cfg.testbed.m2 == pytest.approx(0.135)
    assert cfg.testbed.l_max == pytest.approx(0.4330, abs=1e-4)
    assert cfg.drivetrain.i_bs == pytest.approx(314.16, abs=0.01)
    assert cfg.drivetrain.m_dt == pytest.approx(115, rel=0.01)
    assert cfg.controller.k0(cfg.testbed.g) == pytest.approx(65.4, abs=0.01)


def test_shipped_file_is_the_commented_dump():
    """The shipped default file is exactly what `config show` prints, so units are documented in it."""
    assert C.default_text() == C.dump_yaml(C.load())


def test_round_trip_yaml_struct_yaml_is_lossless(cfg, tmp_path):
    text = C.dump_yaml(cfg)
    path = tmp_path / "c.yaml"
    path.write_text(text)
    again = C.load(path)
    assert again == cfg
    assert C.dump_yaml(again) == text


def test_partial_file_merges_onto_defaults(tmp_path, cfg):
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n  delta_w: 3\nsim:\n  contacts:\n    k_g: 2e6\n")
    c = C.load(path)
    assert c.controller.delta_w == 3.0 and c.sim.contacts.k_g == 2e6
    assert c.controller.l0 == cfg.controller.l0 and c.sim.contacts.a_g == cfg.sim.contacts.a_g


def test_replace_changes_one_key_and_validates(cfg):
    c = C.replace(cfg, {"controller.delta_w": 2.5})
    assert c.controller.delta_w == 2.5 and cfg.controller.delta_w != 2.5
    with pytest.raises(C.ConfigError, match=r"controller.delta_w: -1 is below the minimum 0 \[J\]"):
        C.replace(cfg, {"controller.delta_w": -1})


BAD = {
    "wrong_type": ("controller:\n  delta_w: lots\n", 'controller.delta_w: "lots" is not a number [J]'),
    "below_min": ("controller:\n  delta_w: -3\n", "controller.delta_w: -3 is below the minimum 0 [J]"),
    "above_max": ("controller:\n  i_max: 80\n", "controller.i_max: 80 is above the maximum 50 [A]"),
    "unknown_key": ("controller:\n  delta_ww: 3\n", "controller.delta_ww: unknown key (did you mean 'delta_w'?)"),
    "unknown_section": ("contoller:\n  delta_w: 3\n", "contoller: unknown key (did you mean 'controller'?)"),
    "negative_mass": ("testbed:\n  m1: -1.0\n", "testbed.m1: -1 must be greater than 0 [kg]"),
    "switch_order": (
        "controller:\n  x_h_minus: 0.5\n",
        "controller.x_h_minus: 0.5 must be below controller.x_h_plus (0.45)",
    ),
    "bad_literal": ("controller:\n  schedule: wobble\n", 'controller.schedule: "wobble" is not one of'),
    "bool_for_number": ("loop:\n  rate_hz: true\n", "loop.rate_hz: true is not a number [Hz]"),
    "float_for_int": ("loop:\n  cpu: 1.5\n", "loop.cpu: 1.5 is not an integer"),
    "not_a_mapping": ("controller: 3\n", "controller: 3 is not a mapping"),
    "nan": ("controller:\n  delta_w: .nan\n", "controller.delta_w: nan is not a finite number [J]"),
    "syntax": ("controller:\n  delta_w: [1, 2\n", "YAML syntax error"),
    "top_level_list": ("- 1\n- 2\n", "the top level must be a mapping"),
    "x0_above_l0": ("controller:\n  x0: 0.6\n", "controller.x0: 0.6 must be below controller.l0 (0.5)"),
    "bad_list_item": ("api:\n  allowed_uids: [1, x]\n", 'api.allowed_uids[1]: "x" is not an integer'),
    "self_locking_screw": ("drivetrain:\n  rho_bs: 0.4\n", "drivetrain.rho_bs: 0.4 must be below drivetrain.alpha_bs"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_config_gives_specific_message(tmp_path, name):
    text, message = BAD[name]
    path = tmp_path / f"{name}.yaml"
    path.write_text(text)
    with pytest.raises(C.ConfigError) as err:
        C.load(path)
    assert any(message in p for p in err.value.problems), err.value.problems


def test_every_problem_is_reported_not_just_the_first(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n  delta_w: -3\n  i_max: x\ntestbed:\n  m1: -1\n  bogus: 1\n")
    with pytest.raises(C.ConfigError) as err:
        C.load(path)
    assert len(err.value.problems) == 4, err.value.problems


def test_missing_file(tmp_path):
    with pytest.raises(C.ConfigError, match="file not found"):
        C.load(tmp_path / "nope.yaml")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "hopperd", *args], capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("name", sorted(BAD))
def test_config_check_exits_nonzero_with_message(tmp_path, name):
    text, message = BAD[name]
    path = tmp_path / "c.yaml"
    path.write_text(text)
    r = _cli("config", "check", str(path))
    assert r.returncode == 2
    assert message in r.stderr


def test_config_check_missing_file_exits_nonzero(tmp_path):
    r = _cli("config", "check", str(tmp_path / "missing.yaml"))
    assert r.returncode == 2 and "file not found" in r.stderr


def test_config_check_good_file_and_show(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n  delta_w: 3\n")
    assert _cli("config", "check", str(path)).returncode == 0
    r = _cli("config", "show", str(path))
    assert r.returncode == 0
    assert "delta_w: 3.0  # [J]" in r.stdout


def test_parse_assignment():
    assert C.parse_assignment("controller.delta_w=3") == ("controller.delta_w", 3)
    assert C.parse_assignment("controller.schedule=constant") == ("controller.schedule", "constant")
    with pytest.raises(C.ConfigError):
        C.parse_assignment("nonsense")
