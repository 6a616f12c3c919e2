"""Sweep specs: the plan a spec expands to (grid, zip, random), its seeds and keys, and the errors it is refused
with."""

from __future__ import annotations

import pytest

from hopperd.sweep import spec as S
from hopperd.sweep.cell import build_config

pytestmark = pytest.mark.unit

SHIPPED = ("pid_map", "pid_map_limited", "pid_map_thesis", "pulley", "x_h_plus")


def test_the_pid_map_is_the_thesis_grid_with_one_reference():
    sp = S.load("pid_map")
    kp, kd = sp.axes["controller.pid.k_p"], sp.axes["controller.pid.k_d"]
    assert kp == [0.1, 0.3, 0.5, 0.7, 0.9, 1.1, 1.3, 1.5, 1.7, 1.9]
    assert kd == [0.01, 0.03, 0.05, 0.07, 0.09, 0.11, 0.13, 0.15, 0.17, 0.19]
    cells = sp.cells()
    assert len(cells) == 101 and cells[-1].label == "without PID"
    assert {(c.overrides["controller.pid.k_p"], c.overrides["controller.pid.k_d"]) for c in cells[:100]} == {
        (p, d) for p in kp for d in kd
    }
    assert len({c.key for c in cells}) == 101  # one result file per cell
    assert {c.seed for c in cells} == {0}  # seeds: same
    assert sp.duration == 3.0 and sp.full_base()["sim.actuator"] == "ideal_unlimited"


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_spec_loads_and_its_first_cell_is_a_valid_configuration(name):
    sp = S.load(name)
    cell = sp.cells()[0]
    cfg, derived = build_config(sp.full_base(), cell.overrides, sp.derived)
    for key, value in cell.overrides.items():
        node = cfg
        for part in key.split("."):
            node = getattr(node, part)
        assert node == value
    if sp.derived:  # k_I = (1 + k_P)^2 / (4 k_D) (4.17)
        kp, kd = cell.overrides["controller.pid.k_p"], cell.overrides["controller.pid.k_d"]
        assert cfg.controller.pid.k_i == pytest.approx((1 + kp) ** 2 / (4 * kd)) == derived["controller.pid.k_i"]


def test_keys_follow_what_the_result_depends_on_and_seeds_are_per_cell_by_default():
    data = {"base": {"controller": {"delta_w": 4.0}}, "grid": {"controller.pid.k_p": [0.5, 1.0]}}
    a, b = S.parse(data).cells(), S.parse(data).cells()
    assert [c.key for c in a] == [c.key for c in b] and [c.seed for c in a] == [c.seed for c in b]
    assert a[0].seed != a[1].seed  # per_cell
    assert S.parse(data, duration=1.0).cells()[0].key != a[0].key
    assert S.parse({**data, "base": {"controller.delta_w": 3.0}}).cells()[0].key != a[0].key
    assert S.parse(data, extra_base={"controller.delta_w": 3.0}).cells()[0].key != a[0].key
    assert S.parse(data).full_base() == {"controller.delta_w": 4.0}  # nested and dotted alike
    # a cell's seed and key do not depend on where it stands in the grid
    grown = S.parse({**data, "grid": {"controller.pid.k_p": [0.25, 0.5, 1.0]}}).cells()
    assert (grown[1].key, grown[1].seed) == (a[0].key, a[0].seed)


def test_zip_and_random_plans():
    z = S.parse({"zip": {"controller.delta_w": [1, 2, 3], "controller.x_h_plus": [0.4, 0.42, 0.44]}}).cells()
    assert [(c.overrides["controller.delta_w"], c.overrides["controller.x_h_plus"]) for c in z] == [
        (1, 0.4),
        (2, 0.42),
        (3, 0.44),
    ]
    rnd = {
        "seed": 7,
        "random": {
            "n": 5,
            "keys": {"controller.delta_w": {"low": 1.0, "high": 6.0}, "drivetrain.r_p": {"choices": [0.04, 0.049]}},
        },
    }
    a, b = S.parse(rnd).cells(), S.parse(rnd).cells()
    assert [c.overrides for c in a] == [c.overrides for c in b] and len(a) == 5
    assert all(1.0 <= c.overrides["controller.delta_w"] < 6.0 for c in a)
    assert {c.overrides["drivetrain.r_p"] for c in a} <= {0.04, 0.049}
    assert [c.overrides for c in S.parse({**rnd, "seed": 8}).cells()] != [c.overrides for c in a]


@pytest.mark.parametrize(
    "data, message",
    [
        ({"grid": {"controller.delta_w": [1]}, "zip": {"controller.delta_w": [1]}}, "give one of grid, zip, random"),
        ({"zip": {"controller.delta_w": [1, 2], "controller.x0": [0.2]}}, "as many values"),
        ({"grid": {"controller.delta_w": {"start": 1, "stop": 0, "step": 1}}}, "stop >= start"),
        ({"metrics": ["f_err_int", "bogus"]}, "unknown bogus"),
        ({"derived": {"controller.pid.k_i": "magic"}}, "derived"),
        ({"duration": -1}, "duration"),
        ({"grid": {"controller.delta_w": [1]}, "plot": {"x": "controller.x0"}}, "plot.x"),
        ({"gird": {}}, "unknown key(s) gird"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_key(data, message):
    with pytest.raises(S.SpecError, match=message.replace("(", r"\(").replace(")", r"\)")):
        S.parse(data, "my.yaml")


def test_a_spec_is_found_by_path_or_by_shipped_name(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("grid: {controller.delta_w: [1, 2]}\n")
    assert S.load(str(p)).name == "s"
    assert S.find("pulley").name == "pulley.yaml"
    with pytest.raises(S.SpecError, match="shipped: .*pid_map"):
        S.find("no_such_spec")


def test_push_max_is_the_longest_push_so_the_stall_timeout_bounds_it():
    """The metric push_max [s]: with a 0.15 s stall timeout and an x_h+ the leg cannot reach, every push ends in the
    timeout, so the longest lasts the timeout (to the tick); with the shipped timeout and x_h+ the pushes are hops."""
    from hopperd.sweep.cell import run_cell

    job = {"base": {}, "derived": {}, "seed": 0, "duration": 2.0, "tare": None}
    stalled = run_cell({**job, "overrides": {"controller.stall_timeout": 0.15, "controller.x_h_plus": 0.6}})
    assert stalled["status"] == "ok" and stalled["stalls"] >= 2, stalled
    assert stalled["push_max"] == pytest.approx(0.15, abs=2e-3)
    hopping = run_cell({**job, "overrides": {}})
    assert hopping["stalls"] == 0 and 0.1 < hopping["push_max"] < 1.0, hopping
