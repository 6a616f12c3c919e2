"""Configuration: shipped defaults equal PHYSICS.md, lossless YAML round trip, one clear error per problem."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from control import laws
from hopperd import config as C

pytestmark = pytest.mark.unit

# The thesis set-up as PHYSICS.md lists it (the specification the defaults must reproduce).
DOCUMENTED = {
    "testbed.l1": 0.25,
    "testbed.w1": 0.005,
    "testbed.h1": 0.04,
    "testbed.rho_al": 2700,
    "testbed.m1": 1.102,
    "testbed.m3": 0.3,
    "testbed.m4": 0.297,
    "testbed.g": 9.81,
    "testbed.phi_max": math.radians(120),
    "testbed.x_hs": 0.2,
    "testbed.x_f_max": 0.2,
    "testbed.l_min": 0.05,
    "drivetrain.r_p": 0.034,
    "drivetrain.eta_c": 0.9,
    "drivetrain.k_c": 556650,
    "drivetrain.k_m": 0.0136,
    "drivetrain.r_m": 0.102,
    "drivetrain.l_m": 16.3e-6,
    "drivetrain.k_e": 60 / (700 * 2 * math.pi),
    "drivetrain.theta_m": 3.33e-6,
    "drivetrain.i_t": 91 / 6,
    "drivetrain.eta_t": 0.81,
    "drivetrain.theta_t": 1.5e-6,
    "drivetrain.p_bs": 0.02,
    "drivetrain.d_bs": 0.02,
    "drivetrain.l_bs": 0.428,
    "drivetrain.theta_bs": 5.3e-5,
    "drivetrain.alpha_bs": 0.31,
    "drivetrain.rho_bs": 0.06,
    "drivetrain.eta_bs": 0.72,
    "drivetrain.d_m": 5e-5,
    "drivetrain.u_supply": 24,
    "drivetrain.i_supply_max": 10.5,
    "controller.i_max": 10.5,
    "controller.m": 1.0,
    "controller.l0": 0.5,
    "controller.x0": 0.2,
    "controller.x_h_plus": 0.45,
    "controller.x_h_minus": 0.22,
    "controller.i_m_plus": 1.0,
    "controller.i_m_minus": -2.5,
    "controller.thermal.i_cont": 5.0,
    "controller.thermal.i_peak": 15.0,
    "calibration.load_cell_dt.u_zero": 0.0332223,
    "calibration.load_cell_dt.k_den": 2.56466,
    "calibration.load_cell_dt.k_scale": 1e5,
    "calibration.load_cell_dt.f_preload": 200,
    "calibration.load_cell_dt.window": 20,
    "calibration.load_cell_dt.amp_gain": 100,
    "calibration.load_cell_grf.u_zero": 0.0215042,
    "calibration.load_cell_grf.k_den": 6.51085,
    "calibration.current_monitor.u_min": -4.0,
    "calibration.current_monitor.u_max": 4.0,
    "calibration.current_monitor.adc_bits": 12,
    "sim.contacts.a_g": 0.25e9,
    "sim.contacts.b_g": 3,
    "sim.contacts.k_g": 1e6,
    "sim.contacts.d_g": 100,
    "sim.contacts.k_ks": 2e5,
    "sim.contacts.d_ks": 300,
    "sim.friction.tanh_gain": 800,
    "sim.friction.hip.f_s": 5,
    "sim.friction.hip.f_c": 4,
    "sim.friction.hip.f_v": 5,
    "sim.friction.hip.v_s": 0.001,
    "sim.friction.foot.f_s": 4.5,
    "sim.friction.foot.f_c": 3.6,
    "sim.friction.foot.f_v": 5,
    "sim.friction.drivetrain.f_s": 5,
    "sim.friction.drivetrain.f_c": 4,
    "sim.friction.drivetrain.f_v": 5,
    "sim.friction.screw.f_s": 290,
    "sim.friction.screw.f_c": 29,
    "sim.friction.screw.f_v": 0,
    "sim.friction.screw.v_s": 0.003,
    "sim.friction.screw.delta": 1,
    "sim.friction.k_bsv": 10,
    "sim.friction.brake_tanh": 30,
    "sim.friction.brake_exp": 80,
    "sim.escon.tau_i": 0.3e-3,
}


def _get(cfg, dotted):
    obj = cfg
    for part in dotted.split("."):
        obj = getattr(obj, part)
    return obj


@pytest.mark.parametrize("key", sorted(DOCUMENTED))
def test_default_equals_documented_value(cfg, key):
    assert _get(cfg, key) == pytest.approx(DOCUMENTED[key], rel=1e-9), key


def test_derived_quantities_match_physics_page(cfg):
    assert cfg.testbed.m2 == pytest.approx(0.135)
    assert cfg.testbed.l_max == pytest.approx(0.4330, abs=1e-4)
    assert cfg.drivetrain.i_bs == pytest.approx(314.16, abs=0.01)
    assert cfg.drivetrain.m_dt == pytest.approx(115, rel=0.01)
    assert laws.k0(cfg.controller, cfg.testbed.g) == pytest.approx(65.4, abs=0.01)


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


# --------------------------------------------------------------------------- hardening (issue 13)
def _problems(tmp_path, text):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(C.ConfigError) as err:
        C.load(path)
    return err.value.problems


def test_duplicate_key_is_an_error_naming_key_and_lines(tmp_path):
    problems = _problems(tmp_path, "loop:\n  cpu: 0\n  rate_hz: 500\n  cpu: -1\n")
    assert problems == ['line 4: duplicate key "cpu" (first given at line 2; each key may appear once per mapping)']


def test_duplicate_key_in_a_flow_mapping_and_a_duplicate_section(tmp_path):
    problems = _problems(tmp_path, "api: {max_line: 1000, max_line: 2000}\nloop:\n  cpu: 0\nloop:\n  cpu: 0\n")
    assert any('line 1: duplicate key "max_line"' in p for p in problems), problems
    assert any('line 4: duplicate key "loop" (first given at line 2' in p for p in problems), problems


CROSS = {
    "safety_x_h": (
        "safety:\n  x_h_min: 0.5\n  x_h_max: 0.1\n",
        "safety.x_h_min: 0.5 must be below safety.x_h_max (0.1)",
    ),
    "pot_c2_range": (
        "calibration:\n  pot_c2:\n    u_min: 4.0\n    u_max: 1.0\n",
        "calibration.pot_c2.u_min: 4 must be below calibration.pot_c2.u_max (1)",
    ),
    "analog_range": (
        "hal:\n  serial:\n    analog_v_min: 0.0\n    analog_v_max: 0.0\n",
        "hal.serial.analog_v_min: 0 [V] must be below hal.serial.analog_v_max (0 [V])",
    ),
    "set_value_outside_input": (
        "hal:\n  serial:\n    analog_v_max: 5.0\n",
        "hal.serial.analog_v_at_plus_imax: 10 [V] is outside the ESCON input range",
    ),
    "pwm_equal": (
        "hal:\n  serial:\n    pwm_duty_at_minus_imax: 0.5\n    pwm_duty_at_plus_imax: 0.5\n",
        "hal.serial.pwm_duty_at_minus_imax: 0.5 must differ from hal.serial.pwm_duty_at_plus_imax",
    ),
    "node_ids": (
        "hal:\n  canopen:\n    host_node_id: 1\n",
        "hal.canopen.host_node_id: 1 must differ from hal.canopen.node_id",
    ),
    "spin_period": (
        "loop:\n  rate_hz: 2000\n  spin: 0.0008\n",
        "loop.spin: 0.0008 [s] must be below the tick period 1/loop.rate_hz (0.0005 s)",
    ),
    "heartbeat_period": (
        "loop:\n  rate_hz: 100\n  heartbeat_timeout: 0.005\n",
        "loop.heartbeat_timeout: 0.005 [s] must be longer than the tick period",
    ),
    "rest_outside_safety": ("testbed:\n  x_hs: 0.1\n", "testbed.x_hs: 0.1 is outside the plausible hip range"),
}


@pytest.mark.parametrize("name", sorted(CROSS))
def test_cross_field_checks(tmp_path, name):
    text, message = CROSS[name]
    problems = _problems(tmp_path, text)
    assert any(message in p for p in problems), problems


def test_loop_cpu_must_be_usable_by_this_process(tmp_path):
    import os

    bad = max(os.sched_getaffinity(0)) + 1
    path = tmp_path / "c.yaml"
    path.write_text(f"loop:\n  cpu: {bad}\n")
    with pytest.raises(C.ConfigError) as err:
        C.load(path, this_host=True)
    problems = err.value.problems
    assert len(problems) == 1 and problems[0].startswith(f"loop.cpu: {bad} is not a CPU this process may use"), problems
    assert "-1 = no affinity" in problems[0]
    r = _cli("config", "check", str(path))
    assert r.returncode == 2 and f"loop.cpu: {bad} is not a CPU this process may use" in r.stderr, r.stderr
    r = _cli("run", "--sim", "--config", str(path))  # refused before anything starts
    assert r.returncode == 2 and f"loop.cpu: {bad} is not a CPU" in r.stderr, r.stderr
    # a client only reads the socket path: it works whatever loop.cpu says (an e-stop must get through)
    assert C.load(path).loop.cpu == bad
    from hopperd.config_check import host_checks

    cfg = C.load()
    assert host_checks(C.replace(cfg, {"loop.cpu": 5}), cpus={0, 1, 2, 5}) == []
    (msg,) = host_checks(C.replace(cfg, {"loop.cpu": 7}), cpus={0, 1, 2, 5})
    assert "one of 0-2, 5; 4 usable" in msg
    # a running daemon narrows its own affinity: rebuilding the config in it (set) is not judged by that
    assert C.replace(cfg, {"loop.cpu": bad}).loop.cpu == bad


def test_file_above_the_size_cap_is_refused_unread(tmp_path):
    import time

    path = tmp_path / "big.yaml"
    line = "  unknown_key_{}: 1\n"
    with open(path, "w") as f:  # 50 MB of unknown keys: before the cap, minutes and gigabytes
        f.write("controller:\n")
        f.writelines(line.format(i) for i in range(50_000_000 // len(line.format(0))))
    t0 = time.monotonic()
    with pytest.raises(C.ConfigError) as err:
        C.load(path)
    elapsed = time.monotonic() - t0
    assert err.value.problems == [
        f"file size: {path.stat().st_size} bytes is above the limit of {C.MAX_CONFIG_BYTES} "
        "bytes (1 MiB; a configuration lists only the keys it changes)"
    ]
    assert elapsed < 10.0, elapsed


def test_problems_are_capped_and_did_you_mean_is_computed_only_for_those_listed(tmp_path, monkeypatch):
    from hopperd import config_check

    calls = []
    real = config_check.difflib.get_close_matches
    monkeypatch.setattr(config_check.difflib, "get_close_matches", lambda *a, **k: calls.append(1) or real(*a, **k))
    n = 3000
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n" + "".join(f"  delta_w{i}: 1\n" for i in range(n)))
    with pytest.raises(C.ConfigError) as err:
        C.load(path)
    p = err.value.problems
    assert len(p) == config_check.MAX_PROBLEMS + 1
    assert p[0] == "controller.delta_w0: unknown key (did you mean 'delta_w'?)"
    assert p[-1] == f"... and {n - config_check.MAX_PROBLEMS} more problem(s) not listed"
    assert str(err.value).startswith(f"{path}: {n} problem(s)")
    assert len(calls) == config_check.MAX_PROBLEMS


def test_not_utf8_and_too_deep_are_config_errors(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_bytes(b"loop:\n  cpu: \xff\n")
    with pytest.raises(C.ConfigError, match="not UTF-8 text"):
        C.load(path)
    path.write_text("a: " + "[" * 100_000 + "]" * 100_000 + "\n")
    with pytest.raises(C.ConfigError, match="YAML"):
        C.load(path)


def test_config_check_cli_reports_a_duplicate_key(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("controller:\n  delta_w: 3\n  delta_w: 4\n")
    r = _cli("config", "check", str(path))
    assert r.returncode == 2 and 'line 3: duplicate key "delta_w" (first given at line 2' in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_every_shipped_preset_is_a_valid_overlay():
    assert C.presets(), "no presets shipped"
    for name in C.presets():
        C.load(f"preset:{name}")


def test_the_thesis_mfile_preset_holds_the_mfiles_friction():
    """Appendix A.2.1: rho_spindel 0.016; F_s_sp 350, F_c_sp 3/10 of it; bearings F_s 5, F_c = 8/10 (the '%' in
    'F_c=8/10%F_s' starts a MATLAB comment), F_v 5; foot 4.5, 3.6, 1; k_v_sp 10."""
    cfg = C.load("preset:thesis-mfile")
    f = cfg.sim.friction
    assert cfg.drivetrain.rho_bs == 0.016 and (f.screw.f_s, f.screw.f_c) == (350.0, 105.0) and f.k_bsv == 10.0
    assert (
        (f.hip.f_s, f.hip.f_c, f.hip.f_v) == (5.0, 0.8, 5.0) == (f.drivetrain.f_s, f.drivetrain.f_c, f.drivetrain.f_v)
    )
    assert (f.foot.f_s, f.foot.f_c, f.foot.f_v) == (4.5, 3.6, 1.0)
    assert cfg.controller == C.load().controller  # friction only


def test_an_unknown_preset_names_the_ones_there_are():
    with pytest.raises(C.ConfigError, match="no preset 'nope': the presets are thesis-mfile"):
        C.load("preset:nope")
