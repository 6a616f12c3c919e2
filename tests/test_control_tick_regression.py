"""ControlCore.tick regression: every TickOutput field, tick by tick, bit-identical to main's recorded tick.

`tests/data/control_tick_main.npz` was recorded with the tick of main at d3e6f0a and recorded again when (3.4)/(3.8)
were read as the calibration fits they are (the samples' load-cell voltages changed with the law; every field not
derived from a force came out bit for bit as in the d3e6f0a recording, the forces within the sensor noise): raw samples
of the benchmark's synthetic hop, the configurations and every output field of five scenarios
(modes, schedules, PID, faults, clearing, a parameter change, repeated samples). The tick is
the one production runs (there is no second copy of it to compare with); a change of
behaviour shows here as the first field and tick that differ.

Floats are compared by their bit patterns (so -0.0 != 0.0 and NaN == NaN of the same payload).
Regenerate the fixture only from a known-good tick: `python tests/test_control_tick_regression.py`.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from control.core import ControlCore, TickOutput
from control.row import FAULT_STALL_LIMIT
from hal.types import Sample
from hopperd import config as C
from hopperd.config_check import without_removed

pytestmark = pytest.mark.unit

FIXTURE = Path(__file__).parent / "data" / "control_tick_main.npz"
DT = 1e-3
REST = 250  # ticks at rest before the tare (the tare averages the last 200)
HOP = 720  # hopping ticks: just over one 0.71 s hop period

SAMPLE_FLOATS = ("t_dev", "u_pot", "u_lc_dt", "u_lc_grf", "u_imon", "u_pot_c2")
SAMPLE_INTS = ("seq", "acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z", "enc_m", "status", "code")

# name -> (config changes, events by hop tick index). Events run before that tick's sample:
# ("repeat", n) ticks the previous sample n more times (same seq: nothing new), ("bad", field,
# value) ticks a corrupted copy instead, ("set", changes) calls set_controller, ("stop",),
# ("start",), ("clear",) the lifecycle calls.
SCENARIOS: dict[str, tuple[dict, dict]] = {
    "vmc": (
        {},
        {
            100: [("repeat", 2)],
            400: [("bad", "u_pot", math.nan)],
            420: [("clear",), ("start",)],
            500: [("set", {"controller.delta_w": 3.0, "controller.i_max": 8.0})],
            600: [("bad", "seq", 10_000)],
            610: [("clear",), ("start",)],
        },
    ),
    "vmc_pid_kalveram": (
        {"controller.pid.enabled": True, "controller.schedule": "kalveram"},
        {
            300: [("stop",)],
            330: [("start",)],
            450: [("repeat", 3)],
        },
    ),
    "pid_force": (
        {"controller.mode": "pid_force", "controller.schedule": "bang_bang"},
        {
            200: [("bad", "u_lc_dt", math.inf)],
            210: [("clear",), ("start",)],
        },
    ),
    # the bench's cable carriage reads slightly below 0 V at rest: widen the SEA pot's ADC range
    "sea_position": (
        {"drivetrain.layout": "series_elastic", "controller.mode": "sea_position", "calibration.pot_c2.u_min": -1.0},
        {
            500: [("bad", "u_pot_c2", 9.0)],
            520: [("clear",), ("start",)],
        },
    ),
    # a 0.1 s timeout and a FALL that ends at once: PUSH stalls twice in 0.2 s, the second one faults
    "stall": (
        {
            "controller.schedule": "bang_bang",
            "controller.pid.enabled": True,
            "controller.stall_limit": 2,
            "controller.stall_timeout": 0.1,
            "controller.stall_rest": 0.0,
            "controller.x_h_minus": 0.44,
        },
        {
            450: [("clear",), ("start",), ("set", {"controller.schedule": "continuous"})],
            600: [("set", {"controller.schedule": "constant", "controller.k_const": 80.0})],
        },
    ),
}


# --------------------------------------------------------------------------- scenarios
def make_core(cfg) -> ControlCore:
    return ControlCore(cfg.testbed, cfg.drivetrain, cfg.calibration, cfg.estimator, cfg.controller, cfg.safety, DT)


def samples_from_arrays(arrays: dict) -> list[Sample]:
    n = len(arrays["seq"])
    out = []
    for k in range(n):
        s = Sample()
        for f in SAMPLE_FLOATS:
            setattr(s, f, float(arrays[f][k]))
        for f in SAMPLE_INTS:
            setattr(s, f, int(arrays[f][k]))
        s.ready = bool(arrays["ready"][k])
        out.append(s)
    return out


def run_scenario(cfg, samples: list[Sample], events: dict, tick) -> dict[str, list]:
    """Drive a core through REST ticks, a tare, start and the hop with its events; every TickOutput field per tick."""
    core = make_core(cfg)
    rows: dict[str, list] = {name: [] for name in TickOutput.FIELDS}

    def step(s):
        o = tick(core, s)
        for name in TickOutput.FIELDS:
            rows[name].append(getattr(o, name))

    for s in samples[:REST]:
        step(s)
    core.tare(samples[REST - 200 : REST])
    core.start()
    prev = samples[REST - 1]
    for k, s in enumerate(samples[REST:]):
        for ev in events.get(k, ()):
            kind = ev[0]
            if kind == "repeat":
                for _ in range(ev[1]):
                    step(prev)
            elif kind == "bad":
                s = _copy(s)
                setattr(s, ev[1], ev[2])
            elif kind == "set":
                core.set_controller(C.replace(cfg, ev[1]).controller)
            elif kind == "stop":
                core.stop()
            elif kind == "start":
                core.start()
            elif kind == "clear":
                core.clear_fault()
        step(s)
        prev = s
    return rows


def _copy(s: Sample) -> Sample:
    t = Sample()
    t.copy_from(s)
    return t


def scenario_config(stored: dict, changes: dict):
    """The recorded configuration (merged onto today's defaults, so added keys keep loading; removed ones
    dropped), then the changes."""
    base = C.from_dict(C.merge(C.to_dict(C.load()), without_removed(stored)), "fixture")
    return C.replace(base, changes) if changes else base


def to_array(name: str, values: list) -> np.ndarray:
    if name == "fault_reason":
        return np.array(values, dtype=np.str_)
    if isinstance(values[0], bool):
        return np.array(values, dtype=np.bool_)
    if isinstance(values[0], int):
        return np.array(values, dtype=np.int64)
    return np.array(values, dtype=np.float64)


def assert_same(name: str, got: np.ndarray, want: np.ndarray, scenario: str) -> None:
    assert got.shape == want.shape, f"{scenario}.{name}: {got.shape} ticks vs {want.shape}"
    if want.dtype == np.float64:
        assert got.dtype == np.float64, f"{scenario}.{name}: dtype {got.dtype}"
        diff = np.flatnonzero(got.view(np.int64) != want.view(np.int64))
    else:
        diff = np.flatnonzero(got != want)
    if diff.size:
        k = diff[0]
        pytest.fail(f"{scenario}.{name}: {diff.size} ticks differ, first at tick {k}: got {got[k]!r}, main {want[k]!r}")


@functools.lru_cache(maxsize=1)
def recording():
    """(stored config, samples, arrays) of the fixture, read once."""
    with np.load(FIXTURE) as z:
        data = {key: z[key] for key in z.files}
    stored = json.loads(str(data["config_json"]))
    samples = samples_from_arrays({k[len("sample__") :]: v for k, v in data.items() if k.startswith("sample__")})
    return stored, samples, data


@pytest.fixture(scope="module")
def recorded():
    return recording()


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_tick_matches_main_bit_for_bit(recorded, scenario):
    stored, samples, data = recorded
    changes, events = SCENARIOS[scenario]
    rows = run_scenario(scenario_config(stored, changes), samples, events, lambda core, s: core.tick(s))
    for name in TickOutput.FIELDS:
        assert_same(name, to_array(name, rows[name]), data[f"{scenario}__{name}"], scenario)


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_the_compiled_tick_matches_the_interpreted_one_bit_for_bit(recorded, scenario):
    """The same recorded samples through core_tick compiled by numba (the simulator's path) give every field, tick
    by tick, as CPython's run of the same functions gives it (the fixture holds that run: the test above)."""
    from sim_backend.physics.control_kernel import compiled_tick

    stored, samples, data = recorded
    changes, events = SCENARIOS[scenario]
    rows = run_scenario(scenario_config(stored, changes), samples, events, compiled_tick)
    for name in TickOutput.FIELDS:
        assert_same(name, to_array(name, rows[name]), data[f"{scenario}__{name}"], scenario)


@pytest.mark.parametrize("in_fall", ["run", "hold"])
@pytest.mark.parametrize("scenario", ["stall"])  # the PID below its clamp, FALLs between the PUSHes
def test_the_pids_fall_modes_compile_to_the_interpreted_ticks(recorded, scenario, in_fall):
    """controller.pid.in_fall reaches the compiled core (its record carries the mode): through the recorded samples
    the compiled tick gives every field as CPython's does, and the mode changes the PID's current after a FALL."""
    from sim_backend.physics.control_kernel import compiled_tick

    stored, samples, data = recorded
    changes, events = SCENARIOS[scenario]
    cfg = scenario_config(stored, {**changes, "controller.pid.in_fall": in_fall})
    interpreted = run_scenario(cfg, samples, events, lambda core, s: core.tick(s))
    compiled = run_scenario(cfg, samples, events, compiled_tick)
    for name in TickOutput.FIELDS:
        assert_same(name, to_array(name, compiled[name]), to_array(name, interpreted[name]), f"{scenario}/{in_fall}")
    assert not np.array_equal(to_array("i_pid", interpreted["i_pid"]), data[f"{scenario}__i_pid"])


def test_fixture_exercises_what_it_claims(recorded):
    """The recording is not trivially constant: it runs, switches phase, faults and recovers."""
    _, samples, data = recorded
    assert len(samples) == REST + HOP
    for scenario in SCENARIOS:
        active = data[f"{scenario}__active"]
        assert active.any() and not active.all()
        assert len(set(data[f"{scenario}__phase"][active].tolist())) == 2
        assert np.isfinite(data[f"{scenario}__i_cmd"]).all()
    assert set(data["vmc__fault"].tolist()) >= {0, 1, 3}  # NaN, then the sequence gap
    assert (data["stall__fault"] == FAULT_STALL_LIMIT).any() and data["stall__stall_count"].max() == 2
    assert (data["vmc_pid_kalveram__i_pid"] != 0.0).any() and (data["sea_position__x_c2"] != 0.0).any()


# --------------------------------------------------------------------------- regenerating the recording
def write_fixture(path: Path = FIXTURE) -> None:
    """Record the scenarios with the tick in this tree (run only on a known-good tick)."""
    from hopperd.bench import control_core as B

    cfg = C.load()
    stored: dict = {
        k: v
        for k, v in C.to_dict(cfg).items()
        if k in ("testbed", "drivetrain", "calibration", "estimator", "controller", "safety")
    }
    samples = B.synth_samples(cfg, HOP, DT, seed=7, rest=REST)
    arrays: dict[str, np.ndarray] = {"config_json": np.array(json.dumps(stored, sort_keys=True))}
    for f in SAMPLE_FLOATS:
        arrays[f"sample__{f}"] = np.array([getattr(s, f) for s in samples], dtype=np.float64)
    for f in SAMPLE_INTS:
        arrays[f"sample__{f}"] = np.array([getattr(s, f) for s in samples], dtype=np.int64)
    arrays["sample__ready"] = np.array([s.ready for s in samples], dtype=np.bool_)
    samples = samples_from_arrays({k[len("sample__") :]: v for k, v in arrays.items() if k.startswith("sample__")})
    for name, (changes, events) in SCENARIOS.items():
        rows = run_scenario(scenario_config(stored, changes), samples, events, lambda core, s: core.tick(s))
        for field in TickOutput.FIELDS:
            arrays[f"{name}__{field}"] = to_array(field, rows[field])
    path.parent.mkdir(exist_ok=True)
    np.savez_compressed(path, **arrays)  # type: ignore[arg-type]  # numpy's stub types **kwds as its own flag
    print(f"wrote {path} ({path.stat().st_size} bytes)")


if __name__ == "__main__":
    write_fixture()
