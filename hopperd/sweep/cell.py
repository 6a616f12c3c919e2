"""One sweep cell in a worker: its configuration, `simulate()` with a ControlCore, and the run's metrics.

`run_cell(job)` takes and returns plain data (JSON-able dicts), so the same function runs inline,
on the sweep's threads and as a Ray task. An invalid configuration is a result (status `invalid`,
the ConfigError's text), not an exception.

Metrics (METRICS, units in brackets), from the plant's truth of the trace and the core's terms:
- hops, apex / clearance (mean and max over the hops) [m], hop frequency [Hz], knee work per hop
  [J] (∫ τ dφ with the cable's torque τ = η_c r_p F_cable, logs.analysis.hops);
- f_err_int [N s]: the figure of merit (4.12) over the run, as the controller integrates it;
- P_M, the motor's mechanical (shaft) power = motor torque × speed = k_M i_act ω_M with
  ω_M = ẋ_bs i_T i_bs (3.1): its peak and its mean over the run [W]; the electrical input
  U·I = (R_M i + k_E ω_M) i (winding inductance neglected): its peak [W] and its integral per
  hop [J]; NaN for sim.drivetrain ideal_torque, which has no motor;
- peak |i_act| [A] and peak cable force [N]; stall timeouts; the fault (name and reason), if any.
"""

from __future__ import annotations

import functools
import math
import time
import traceback

import msgspec
import numpy as np

METRICS = {
    "hops": "[-] hops (take-off to take-off, logs.analysis)",
    "apex": "[m] mean apex height of the hip over the hops",
    "apex_max": "[m] highest hip apex",
    "clearance": "[m] mean foot clearance over the hops",
    "clearance_max": "[m] highest foot clearance",
    "hop_frequency": "[Hz] mean hop frequency",
    "f_err_int": "[N s] force-tracking error integral (4.12) over the run",
    "p_m_peak": "[W] peak motor shaft power k_M i omega_M",
    "p_m_mean": "[W] mean motor shaft power over the run",
    "p_el_peak": "[W] peak electrical input power (R_M i + k_E omega_M) i",
    "i_peak": "[A] peak |motor current|",
    "f_cable_peak": "[N] peak cable force",
    "knee_work_per_hop": "[J] mean knee work per hop, integral of tau dphi",
    "energy_per_hop": "[J] electrical energy per hop",
    "stalls": "[-] push-phase stall timeouts",
    "push_max": "[s] longest PUSH (one that falls short of x_h+ lasts to the stall timeout, or to the run's end)",
}


def _k_i_model1(cfg):
    from control import laws

    return laws.k_i_critical_model1(cfg.controller.pid.k_p, cfg.controller.pid.k_d)  # (4.17)


def _k_i_model2(cfg):
    from control import laws

    return laws.k_i_critical_model2(cfg.controller.pid.k_p, cfg.controller.pid.k_d, cfg.drivetrain)  # (4.19)


# The rules a spec's `derived:` may name: a value computed from the cell's configuration.
DERIVED = {"k_i_critical_model1": _k_i_model1, "k_i_critical_model2": _k_i_model2}


@functools.lru_cache(maxsize=1)
def _defaults() -> dict:
    from hopperd import config as C

    return C.default_dict()


def build_config(base: dict, overrides: dict, derived: dict):
    """The cell's Config: defaults, then base, then the cell's overrides (dotted keys), then the derived keys
    (each computed from the configuration so far); ConfigError if any step is invalid. Returns (cfg, derived values)."""
    from hopperd import config as C

    data = C.merge(C.merge(_defaults(), C.nest(base)), C.nest(overrides))
    if not derived:
        return C.from_dict(data, "cell"), {}
    # the derived keys are computed from the configuration so far, and the whole is checked once, with them
    try:
        so_far = msgspec.convert(data, C.Config)
    except msgspec.ValidationError:
        C.from_dict(data, "cell")  # raises the ConfigError that names every problem
        raise
    values = {key: float(DERIVED[rule](so_far)) for key, rule in derived.items()}
    return C.from_dict(C.merge(data, C.nest(values)), "cell"), values


def run_batch(jobs: list[dict]) -> list[dict]:
    """`run_cell` for each job, in one worker: the unit Ray hands out."""
    return [run_cell(job) for job in jobs]


def run_cell(job: dict) -> dict:
    """job: {base, overrides, derived, seed, duration, tare} -> the row: status (ok | invalid | error), error,
    the derived values, fault, fault_reason, the METRICS, wall_s."""
    t0 = time.perf_counter()
    from hopperd.config import ConfigError

    row: dict = {"status": "ok", "error": ""}
    try:
        try:
            cfg, values = build_config(job["base"], job["overrides"], job["derived"])
        except (ConfigError, ValueError) as exc:
            return {**row, "status": "invalid", "error": str(exc).replace("\n", " "), "wall_s": 0.0}
        row.update(values)
        row.update(run_metrics(cfg, job["duration"], job["seed"], job.get("tare")))
    except Exception as exc:  # a bug or a numerical failure in one cell: reported, the sweep goes on
        last = traceback.format_exception_only(type(exc), exc)[-1].strip()
        row.update(status="error", error=last)
    row["wall_s"] = round(time.perf_counter() - t0, 4)
    return row


def run_metrics(cfg, duration: float, seed: int, tare: float | None = None) -> dict:
    """Simulate `duration` s with the configured ControlCore (tared first) and measure the run."""
    from control.core import ControlCore
    from sim_backend.physics.simulate import simulate

    core = ControlCore.from_config(cfg)
    tr = simulate(cfg, core, duration, seed=seed, tare=tare)
    return metrics(tr, cfg)


def metrics(tr, cfg) -> dict:
    """The METRICS of one trace (a Trace recorded with a control core) under its configuration."""
    from control.row import fault_name
    from logs import analysis

    d = cfg.drivetrain
    tau = d.eta_c * d.r_p * tr.f_cable
    state = {
        "t": tr.t,
        "x_h": tr.x_h,
        "x_f": tr.x_f,
        "f_grf": tr.f_grf,
        "f_cable": tr.f_cable,
        "tau": tau,
        "phi": tr.phi,
        "f_err_int": tr.f_err_int,
    }
    hs = analysis.hops(state, contact_height=cfg.estimator.contact_height)
    n = len(hs)

    def mean(name):
        v = np.array([getattr(h, name) for h in hs], float)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else math.nan

    def top(name):
        v = np.array([getattr(h, name) for h in hs], float)
        v = v[np.isfinite(v)]
        return float(v.max()) if len(v) else math.nan

    out = {
        "hops": n,
        "apex": mean("apex_x_h"),
        "apex_max": top("apex_x_h"),
        "clearance": mean("clearance"),
        "clearance_max": top("clearance"),
        "hop_frequency": mean("frequency"),
        "f_err_int": float(tr.f_err_int[-1]),
        "knee_work_per_hop": mean("work_tau"),
    }
    if cfg.sim.drivetrain == "ideal_torque":
        out.update(p_m_peak=math.nan, p_m_mean=math.nan, p_el_peak=math.nan, energy_per_hop=math.nan)
    else:
        w = tr.v_bs * (d.i_t * d.i_bs)  # motor speed (3.1) [rad/s]
        i = tr.i_act
        p_m = d.k_m * i * w
        p_el = (d.r_m * i + d.k_e * w) * i
        e_el = float(np.sum(p_el[1:]) * (tr.t[1] - tr.t[0]))
        out.update(
            p_m_peak=float(np.max(p_m)),
            p_m_mean=float(np.mean(p_m[1:])),
            p_el_peak=float(np.max(p_el)),
            energy_per_hop=e_el / n if n else math.nan,
        )
    code = int(tr.fault[-1])
    out.update(
        i_peak=float(np.max(np.abs(tr.i_act))),
        f_cable_peak=float(np.max(tr.f_cable)),
        stalls=int(tr.stall_count[-1]),
        push_max=max(((b - a) * (tr.t[1] - tr.t[0]) for a, b in analysis.pushes(tr.phase[1:])), default=0.0),
        fault=fault_name(code) if code else "",
        fault_reason=tr.meta.get("fault_reason", "") if code else "",
    )
    return out
