"""`hopperd reproduce`: the real command on its cheapest studies ends with one JSON line of honest figures; unknown
names and --list."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from hopperd import cli
from hopperd.reproduce import studies

pytestmark = pytest.mark.unit

CHEAP = ("chapter2", "liftoff")  # closed-form laws, and one 5 s run of the ideal leg at 1 kHz


def _finite(v) -> bool:
    return isinstance(v, bool) or (isinstance(v, (int, float)) and math.isfinite(v))


@pytest.mark.process
def test_cheap_studies_print_their_figures_and_end_with_one_json_line(tmp_path):
    plots = tmp_path / "plots"
    md = tmp_path / "table.md"
    done = subprocess.run(
        [sys.executable, "-m", "hopperd", "reproduce", *CHEAP, "--plots", str(plots), "--markdown", str(md)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    last = json.loads(lines[-1])
    assert set(last) == {"studies", "seconds"} and last["seconds"] > 0
    assert list(last["studies"]) == list(CHEAP)
    for name, st in last["studies"].items():
        assert st["status"] == "ok", (name, st)
        assert st["seconds"] >= 0 and st["figures"], (name, st)
        assert (plots / f"{name}.png").stat().st_size > 0
        for fig_name, f in st["figures"].items():
            what = f"{name}.{fig_name}: {f}"
            assert {"thesis", "project", "ratio", "unit", "source"} <= set(f), what
            assert _finite(f["thesis"]) and _finite(f["project"]), what
            assert f["unit"] and f["source"], what
            if f["thesis"]:
                assert f["ratio"] == pytest.approx(f["project"] / f["thesis"], rel=1e-12), what
            assert f.get("bound") in (None, ">", "<", ">="), what
    # the figures are the runs': the lift-off is where the leg's geometry puts it (near the knee stop, 0.433 m)
    lift = last["studies"]["liftoff"]["figures"]["l_leg_liftoff"]
    assert lift["thesis"] == studies.L_LIFTOFF and 0.40 < lift["project"] < 0.45, lift
    table = "\n".join(lines[:-1])
    assert "l_leg_liftoff" in table and "difference:" in table and "§5.1.2" in table
    # the Markdown table (the README's) has one row per figure, with the JSON's numbers, and one note per study
    rows = [r for r in md.read_text().splitlines() if r.startswith("| `")]
    assert len(rows) == sum(len(st["figures"]) for st in last["studies"].values())
    assert f"| `liftoff` | l_leg_liftoff | {studies.L_LIFTOFF:.4g} | {lift['project']:.4g} |" in md.read_text()
    assert all(f"- `{name}`: " in md.read_text() for name in CHEAP)


def test_an_unknown_study_is_one_line_exit_2_and_nothing_runs(tmp_path, capsys):
    plots = tmp_path / "never"
    rc = cli.main(["reproduce", "liftoff", "no_such_study", "--plots", str(plots)])
    out, err = capsys.readouterr()
    assert rc == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and "no_such_study" in err
    assert all(name in err for name in studies.STUDIES)
    assert not plots.exists()


def test_list_names_every_study_with_what_it_measures(capsys):
    assert cli.main(["reproduce", "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == list(studies.STUDIES)
    assert all(len(line.split(None, 1)[1]) > 20 for line in out)


def test_a_figure_ratio_is_project_over_thesis_and_undefined_without_a_thesis_number():
    f = studies.fig(70.0, 102.9, "W", "§5.1.1", None)
    assert f["ratio"] == pytest.approx(102.9 / 70.0) and "bound" not in f
    assert studies.fig(0, 0, "-", "Fig. 4.11(a)")["ratio"] is None
    assert studies.fig(2500.0, float("nan"), "N", "Fig. 4.13", ">") == {
        "thesis": 2500.0,
        "project": None,
        "ratio": None,
        "unit": "N",
        "source": "Fig. 4.13",
        "bound": ">",
    }
    assert studies.fig(True, False, "check", "Fig. 4.14")["ratio"] == 0.0


def test_the_alternatives_are_the_values_the_thesis_prints_beside_the_shipped_ones():
    """The `alternatives` study's factors: Table 3.8's theta_T, the m-file's eta_spindel and friction, and the slack
    (3.24) leaves as printed (r_p phi0/2 with phi0 = 2 arcsin(x_h0 / 2 l1): 14.0 mm); all of them at once load."""
    from hopperd import config as C

    cfg = C.load()
    factors = {f[0]: f for f in studies._alternative_factors(cfg)}
    assert list(factors) == ["theta_T", "eta_bs", "friction", "slack"]
    assert factors["theta_T"][3] == {"drivetrain.theta_t": 15e-6} and cfg.drivetrain.theta_t == 1.5e-6
    assert factors["eta_bs"][3] == {"drivetrain.eta_bs": 0.85} and cfg.drivetrain.eta_bs == 0.72
    assert (
        factors["friction"][3]["sim.friction.hip.f_c"] == 0.8 and factors["friction"][3]["drivetrain.rho_bs"] == 0.016
    )
    assert (
        factors["slack"][3]["sim.cable_slack"]
        == pytest.approx(0.034 * math.asin(0.2 / 0.5))
        == pytest.approx(0.013992, abs=1e-6)
    )
    every = {k: v for f in factors.values() for k, v in f[3].items()}
    both = C.replace(cfg, every)
    assert both.drivetrain.theta_t == 15e-6 and both.sim.cable_slack > 0.0


def test_the_standing_rate_is_f_err_ints_slope_over_a_push_that_never_reached_x_h_plus():
    """Row 0 (the initial state), a hop (a 0.3 s push), a fall, then a push that stands for 2.2 s while F_err,int
    grows at 150 N s/s: the rate is read over the stand only; a push shorter than STAND_S is no stand."""
    from types import SimpleNamespace

    from control.row import FALL, PUSH
    from logs import analysis

    dt = 1e-3
    t = np.arange(0, 3.0 + dt / 2, dt)
    phase = np.where((t < 0.3) | (t >= 0.8), PUSH, FALL)
    rate = np.where(t < 0.3, 40.0, np.where(t < 0.8, 0.0, 150.0))
    f_err_int = np.concatenate([[0.0], np.cumsum(rate[1:] * dt)])
    tr = SimpleNamespace(t=t, phase=phase, f_err_int=f_err_int)
    assert analysis.pushes(phase[1:]) == [(0, 299), (799, t.size - 1)]
    assert studies._standing_rate(tr) == pytest.approx(150.0, rel=1e-6)
    short = SimpleNamespace(t=t[:1700], phase=phase[:1700], f_err_int=f_err_int[:1700])  # that push: 0.9 s
    assert studies._standing_rate(short) is None
