"""The study table of `hopperd reproduce`: each thesis study a function (config overrides, options) -> its figures
beside the thesis' numbers.

Every study runs the project's own code: `hopperd.sweep.cell.build_config` for its configuration
(defaults, the study's conditions, the caller's overrides), `simulate()` with
`ControlCore.from_config` (or a plain `sample -> i_set` callable), `hopperd.sweep.cell.metrics`
for a run's figures and the sweep engine with a shipped spec for the PID maps, so a figure means
the same here as in `hopperd sweep`. The thesis' numbers are the constants of `thesis.py`, each with
where it is printed. A figure is `fig(thesis, project, unit, source, bound)`: `bound` ">", "<" or
">=" where the thesis gives only a bound; booleans are checks (ratio 1 = as the thesis says).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hopperd.reproduce.thesis import (  # noqa: F401 (names the tests read through this module)
    AT_LIMIT_SHARE,
    DH_REDUCTION,
    DW_BED,
    DW_HOPPING,
    DW_IDEAL,
    DW_LIFTOFF,
    ETA_SPINDEL,
    EXAMPLE_SRC,
    EXAMPLES,
    F_DT_M,
    F_ERR_RATE_3_5,
    F_ERR_REF_3S,
    F_ERR_REF_5S,
    GRF_MAX_RIG,
    I_LOW,
    I_M_MAX,
    L_LIFTOFF,
    LIMIT_10_5,
    LIMITED_RATIO,
    M2,
    MAP_KD_FALLS,
    MAP_KD_WORST,
    MAP_OPT_KD,
    MAP_OPT_KP_MIN,
    MFILE_PRESET,
    OPT_F_ERR,
    OPT_K_D,
    OPT_K_P,
    P_M_PEAK,
    SINE_HZ,
    SINE_I,
    SINE_S,
    SINE_TRAVEL,
    STALLS,
    THETA_T_PRINTED,
)

# ------------------------------------------------------------------ the studies' conditions
HOPPING_S = 10.0  # [s] simulated (Fig. 4.7 shows ten seconds)
EXAMPLE_S = 5.0  # [s] each PID example; F_err,int is read at 3 s (the map's T) and at 5 s (Table 4.2's T)
MAP_S = 3.0  # [s] the map's T (Fig. 4.14)
# §5.1.3 / §5.1.2: the segmented leg without drive-train (ideal torque, unlimited), friction off, the stiffness
# toggling between k0 and k0 + Δk (Kalveram's schedule), no loss-compensation currents (no drive-train to
# compensate; as tests/test_sim_ladder.py runs the ideal source).
IDEAL_LEG = {
    "sim.drivetrain": "ideal_torque",
    "sim.actuator": "ideal_unlimited",
    "sim.friction.enabled": False,
    "controller.schedule": "kalveram",
    "controller.i_m_plus": 0.0,
    "controller.i_m_minus": 0.0,
}
REF_BAND = (0.7, 1.3)  # [-] the band issue 25 asks of the uncontrolled benchmarks (project / thesis)
LIFTOFF_S = 5.0
DW_LIST = (0.25, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)  # [J] the ΔW tried, smallest first
DW_S = 5.0  # [s] per ΔW
CABLE_UNHOOKED = 1e-3  # [N/m] drivetrain.k_c for the drive-train alone: the project has no switch for a detached cable
K_P, K_D = "controller.pid.k_p", "controller.pid.k_d"


@dataclass
class Options:
    quick: bool = False  # PID maps on every other value of each axis of the spec's grid
    workers: int | None = None  # sweep engine processes (None: every CPU)
    stream: Any = None  # sweep progress (None: stderr)


@dataclass
class Outcome:
    figures: dict
    note: str  # one line: what remains different from the thesis, and why
    context: list = field(default_factory=list)  # project figures the thesis gives no number for
    plot: dict | None = None  # {"title", "panels": [...]} or {"sweep": (spec, rows)} (command.plot draws it)


@dataclass(frozen=True)
class Study:
    name: str
    description: str
    run: Callable[[dict, Options], Outcome]


def _py(v):
    """A plain JSON value: bool, int, a finite float, else None."""
    if v is None or isinstance(v, (bool, np.bool_)):
        return None if v is None else bool(v)
    return int(v) if isinstance(v, (int, np.integer)) else (float(v) if math.isfinite(float(v)) else None)


def fig(thesis, project, unit: str, source: str, bound: str | None = None) -> dict:
    """One figure: the thesis' number, the project's, ratio = project / thesis (None where undefined)."""
    t, p = _py(thesis), _py(project)
    ratio = float(p) / float(t) if t is not None and p is not None and float(t) != 0.0 else None
    out = {"thesis": t, "project": p, "ratio": ratio, "unit": unit, "source": source}
    return {**out, "bound": bound} if bound else out


def _cfg(*layers: dict, derived: dict | None = None):
    """(Config, derived values): the shipped defaults, each layer of dotted overrides in turn, the derived keys."""
    from hopperd.sweep import cell

    return cell.build_config({k: v for layer in layers for k, v in layer.items()}, {}, derived or {})


def _run(cfg, duration: float, seed: int = 0, tare: float | None = None):
    from control.core import ControlCore
    from sim_backend.physics.simulate import simulate

    return simulate(cfg, ControlCore.from_config(cfg), duration, seed=seed, tare=tare)


def _head(tr, seconds: float):
    """The trace's first `seconds` (the same run, shorter)."""
    k = int(round(seconds / (tr.t[1] - tr.t[0]))) + 1
    return dataclasses.replace(
        tr, **{f.name: a[:k] for f in dataclasses.fields(tr) if isinstance(a := getattr(tr, f.name), np.ndarray)}
    )


def _f_err_at(tr, seconds: float) -> float:
    """F_err,int (4.12) of a trace at `seconds` (the same run, read earlier: the 3 s of a 5 s run)."""
    return float(tr.f_err_int[int(round(seconds / (tr.t[1] - tr.t[0])))])


def _hops(tr, cfg):
    from logs import analysis

    return analysis.hops(
        {"t": tr.t, "x_h": tr.x_h, "x_f": tr.x_f, "f_grf": tr.f_grf, "f_cable": tr.f_cable},
        contact_height=cfg.estimator.contact_height,
    )


def _legs(tr, label=""):
    return [(tr.t, tr.x_h, f"x_h {label}".strip(), "-"), (tr.t, tr.x_f, f"x_f {label}".strip(), "-")]


# ------------------------------------------------------------------ 1. hopping (Table 4.1, §5.1.1)
def hopping(over: dict, opt: Options) -> Outcome:
    from hopperd.sweep import cell

    cfg, _ = _cfg({"controller.delta_w": DW_HOPPING}, over)
    tr = _run(cfg, HOPPING_S)
    m = cell.metrics(tr, cfg)
    share = float(np.mean(np.abs(tr.i_act[1:]) >= 0.99 * cfg.controller.i_max))
    grf = max((h.peak_grf for h in _hops(tr, cfg)), default=math.nan)
    d = cfg.drivetrain
    p_m = d.k_m * tr.i_act * tr.v_bs * d.i_t * d.i_bs  # shaft power, omega_M by (3.1), as cell.metrics has it
    figures = {
        "p_m_peak": fig(P_M_PEAK, m["p_m_peak"], "W", "§5.1.1, Fig. 5.1"),
        "i_at_limit_share": fig(AT_LIMIT_SHARE, share, "-", "§5.1.1: 'most of the time at its limit'", ">"),
        "i_peak": fig(I_M_MAX, m["i_peak"], "A", "Table 4.1, §5.1.1"),
        "peak_grf": fig(GRF_MAX_RIG, grf, "N", "§3.2.2 (rig experiments)"),
        "stalls": fig(STALLS, m["stalls"], "-", "Fig. 4.11(a)"),
    }
    note = (
        "P_M here is k_M i omega_M (motor torque x speed, as `hopperd sweep`), Fig. 5.1's the load torque x speed; "
        f"the current is at its limit only in PUSH (the fall runs at i_M- = {cfg.controller.i_m_minus:g} A), which "
        "the thesis' 'most of the time' does not separate; the thesis prints no hop rate or height for this run"
    )
    ctx = [
        f"{m['hops']} hops in {HOPPING_S:g} s, {m['hop_frequency']:.3g} Hz, foot clearance {m['clearance']:.4g} m, "
        f"hip apex {m['apex']:.4g} m, mean P_M {m['p_m_mean']:.3g} W, peak cable force {m['f_cable_peak']:.4g} N"
    ]
    plot = {
        "title": f"hopping: default rig, ΔW = {DW_HOPPING:g} J (Table 4.1, Figs. 4.11 / 5.1)",
        "panels": [
            {"ylabel": "position [m]", "lines": _legs(tr), "hlines": [(cfg.controller.x_h_plus, "x_h+")]},
            {"ylabel": "P_M [W]", "lines": [(tr.t, p_m, "k_M i omega_M", "-")], "hlines": [(P_M_PEAK, "thesis")]},
            {
                "ylabel": "i_M [A]",
                "xlabel": "t [s]",
                "lines": [(tr.t, tr.i_act, "i_act", "-")],
                "hlines": [(I_M_MAX, "10.5 A")],
            },
        ],
    }
    return Outcome(figures, note, ctx, plot)


# ------------------------------------------------------------------ 2. PID examples (Figs. 4.13, 4.15, 4.17)
def pid_examples(over: dict, opt: Options) -> Outcome:
    from control.row import PUSH
    from hopperd.sweep import cell
    from hopperd.sweep import spec as S

    sp = S.load("pid_map_thesis", extra_base=over)  # the thesis' conditions: the spec's base, as it ships
    base = sp.full_base()
    ref_over = next(iter(sp.reference.values()), {"controller.pid.enabled": False})
    cfg, _ = _cfg(base, ref_over)
    ref = _run(cfg, EXAMPLE_S, sp.seed, sp.tare)
    figures, ctx, panels = (
        {},
        [f"without PID: F_err,int {_f_err_at(ref, MAP_S):.4g} (3 s), {ref.f_err_int[-1]:.4g} (5 s) N s"],
        [],
    )
    for name, ex_over, rule, th in EXAMPLES:
        cfg, vals = _cfg(base, ex_over, derived={"controller.pid.k_i": rule})
        tr = _run(cfg, EXAMPLE_S, sp.seed, sp.tare)
        head = _head(tr, MAP_S)
        m = cell.metrics(head, cfg)
        push = head.phase[1:] == PUSH
        proj = {
            "k_i": (vals["controller.pid.k_i"], "1/s" if rule.endswith("1") else "A/(N s)"),
            "f_err_int_3s": (m["f_err_int"], "N s"),
            "f_err_int_5s": (tr.f_err_int[-1], "N s"),
            "vs_uncontrolled_5s": (tr.f_err_int[-1] / ref.f_err_int[-1], "-"),
            "i_peak": (m["i_peak"], "A"),
            "i_below_30a_share": (np.mean(np.abs(head.i_act[1:][push]) < I_LOW) if push.any() else math.nan, "-"),
            "f_cable_peak": (m["f_cable_peak"], "N"),
        }
        src = f"Fig. {name[3]}.{name[5:]}, §4.1.4"
        for k, t in th.items():
            value, bound = t if isinstance(t, tuple) else (t, None)
            where = f"{src}: {EXAMPLE_SRC[k]}" if k in EXAMPLE_SRC else src
            figures[f"{name}.{k}"] = fig(value, *proj[k], where, bound)
        ctx.append(
            f"{name}: {m['hops']} hops in 3 s, clearance {m['clearance']:.4g} m, peak |i| {m['i_peak']:.4g} A"
            + (f", fault {m['fault']}" if m["fault"] else "")
        )
        panels.append(
            {
                "ylabel": f"{name} [m]",
                "lines": _legs(_head(tr, MAP_S), "PID")
                + [(x, y, lab, "--") for x, y, lab, _ in _legs(_head(ref, MAP_S), "no PID")],
            }
        )
    panels[-1]["xlabel"] = "t [s]"
    note = (
        "the thesis' uncontrolled benchmark is 214 (3 s) / 513.5 (5 s) N s against the project's; its '153.4, "
        "less than a third of the uncontrolled' fits only the 5 s benchmark, so both periods are shown; model II "
        "with the caption's gains read in A/N ((4.18)-(4.19): k_I 34 comes out so) asks for over 1 kA: the "
        "thesis' '< 30 A most of the time' needs far smaller gains, so the units of Fig. 4.17 are in doubt"
    )
    return Outcome(
        figures,
        note,
        ctx,
        {"title": "PID examples, the thesis' conditions (pid_map_thesis base), ΔW 5 J", "panels": panels},
    )


# ------------------------------------------------------------------ 3./4. the PID maps (Figs. 4.14, 4.18)
def _sweep(name: str, over: dict, opt: Options):
    """The shipped spec's grid (every other value of each axis with --quick) on the sweep engine in a fresh directory:
    (spec, outcome, rows, k_P values, k_D values, F_err,int[k_P, k_D] (NaN: no clean result, i.e. invalid, error or
    fault), (best F_err,int, its k_P, k_D) as `hopperd sweep` picks it, the reference's F_err,int, context lines)."""
    from hopperd.sweep import engine, report
    from hopperd.sweep import spec as S

    sp = S.load(name, extra_base=over)
    if opt.quick and sp.mode == "grid":
        sp = dataclasses.replace(sp, axes={k: v[::2] for k, v in sp.axes.items()})
    with tempfile.TemporaryDirectory(prefix=f"hopperd-reproduce-{name}-") as d:
        out = engine.run(sp, d, workers=opt.workers, stream=opt.stream)
    rows = report.table_rows(sp, out)
    summ = report.summary(sp, rows)
    kps, kds = sorted(sp.axes[K_P]), sorted(sp.axes[K_D])
    z = np.full((len(kps), len(kds)), np.nan)
    for r in rows:
        if not r["label"] and r["status"] == "ok" and not r.get("fault") and r.get("f_err_int") is not None:
            z[kps.index(r[K_P]), kds.index(r[K_D])] = r["f_err_int"]
    c = summ.get("cell", {})
    best = (c.get("f_err_int", math.nan), c.get(K_P, math.nan), c.get(K_D, math.nan))
    ref = next(iter(summ["references"].values()), None)
    ctx = [
        f"{sp.name}: {len(out.plan)} cells ({np.isfinite(z).sum()} clean of {z.size} grid cells, {out.invalid} "
        f"invalid, {out.errors} failed), {out.wall_s:.1f} s on {out.backend}"
    ]
    return sp, out, rows, kps, kds, z, best, ref, ctx


def _map_checks(kps, kds, z, b_kp: float, b_kd: float) -> tuple[bool, bool, bool]:
    """Fig. 4.14's shape on a map z[k_P, k_D]: (the error falls with k_P in every column k_D >= MAP_KD_FALLS, the
    k_D = MAP_KD_WORST column is the worst in every row, the optimum (b_kp, b_kd) lies in the thesis' region)."""
    cols = [j for j, kd in enumerate(kds) if kd >= MAP_KD_FALLS - 1e-9]
    falls = bool(cols) and all(bool(np.all(np.diff(z[:, j]) < 0)) for j in cols)
    worst = (
        MAP_KD_WORST in kds
        and bool(np.isfinite(z).all())
        and all(z[i, kds.index(MAP_KD_WORST)] == z[i].max() for i in range(len(kps)))
    )
    region = b_kp >= MAP_OPT_KP_MIN - 1e-9 and MAP_OPT_KD[0] - 1e-9 <= b_kd <= MAP_OPT_KD[1] + 1e-9
    return falls, worst, bool(region)


def pid_map(over: dict, opt: Options) -> Outcome:
    from hopperd.sweep import cell, engine

    sp, out, rows, kps, kds, z, (best, b_kp, b_kd), ref3, ctx = _sweep("pid_map_thesis", over, opt)
    job = dict(engine.job_of(sp, next(c for c in out.plan if c.label)), duration=5.0)  # Table 4.2's benchmark, 5 s
    ref5 = cell.run_cell(job).get("f_err_int")
    falls, worst, region = _map_checks(kps, kds, z, b_kp, b_kd)
    growth = "?" if ref3 is None or ref5 is None else f"{(ref5 - ref3) / (EXAMPLE_S - MAP_S):.3g}"
    src = "§4.1.4, Fig. 4.14 (Table A.2 withheld)"
    figures = {
        "optimum_f_err_int": fig(OPT_F_ERR, best, "N s", src),
        "optimum_k_p": fig(OPT_K_P, b_kp, "-", src),
        "optimum_k_d": fig(OPT_K_D, b_kd, "s", src),
        "reference_3s": fig(F_ERR_REF_3S, ref3, "N s", "§4.1.4: without control, 3 s"),
        "reference_5s": fig(F_ERR_REF_5S, ref5, "N s", "Table 4.2: the benchmark, 5 s"),
        "falls_with_k_p": fig(True, falls, "check", f"Fig. 4.14: falls with k_P where k_D >= {MAP_KD_FALLS:g}"),
        "k_d_0_01_worst": fig(True, worst, "check", f"Fig. 4.14: k_D = {MAP_KD_WORST:g} worst in every row"),
        "optimum_region": fig(
            True,
            region,
            "check",
            f"Fig. 4.14: optimum at k_P >= {MAP_OPT_KP_MIN:g}, k_D {MAP_OPT_KD[0]:g}-{MAP_OPT_KD[1]:g}",
        ),
    }
    note = (
        f"the spec's grid tops at k_P = {max(kps):g}, below the thesis' optimum k_P = 2 (itself outside the "
        "thesis' stated grid 0.3-1.9); reference_5s: the thesis' uncontrolled error grows by 150 N s/s over 3-5 s, "
        "2.1x its mean rate over 0-3 s, which no steady hopping does (F_err,int(5 s) <= about 2x F_err,int(3 s) when "
        f"every push adds the same), the project's {growth} N s/s; the thesis' own "
        "alternative values against both benchmarks and Fig. 4.14's shape: study `alternatives`"
        + ("; --quick: every other grid value" if opt.quick else "")
    )
    return Outcome(figures, note, ctx, {"sweep": (sp, rows)})


STAND_S = 1.0  # [s] a PUSH this long has stopped hopping: a push ends when the hip reaches x_h+ (0.2-0.5 s here)
# Fig. 4.18 under the ways of the thesis' Simulink model it does not print, each run again by pid_map_limited
LIMITED_VARIANTS = (
    ("no anti-windup (Simulink's default)", {"controller.pid.anti_windup": False}),
    ("the PID's states running on through FALL", {"controller.pid.in_fall": "run"}),
    ("held through FALL", {"controller.pid.in_fall": "hold"}),
    ("the m-file's t_delay_M = 1.82 ms as the current lag", {"sim.escon.tau_i": 1.82e-3}),
)


def _standing(rows, ref: float | None) -> tuple[list, float | None]:
    """(the clean cells of a map that stand: a push of STAND_S or more, so one that never reached x_h+; the best
    F_err,int of the cells that hop throughout over the reference's)."""
    cells = [r for r in rows if not r["label"] and r["status"] == "ok" and not r.get("fault")]
    stood = [r for r in cells if (r.get("push_max") or 0.0) >= STAND_S]
    hopping = [r["f_err_int"] for r in cells if r not in stood]
    return stood, (min(hopping) / ref if hopping and ref else None)


def pid_map_limited(over: dict, opt: Options) -> Outcome:
    from control.row import PUSH

    # Fig. 4.18 is Fig. 4.14's map at the rig's 10.5 A: the thesis' conditions (pid_map_thesis) with the clamp
    sp, out, rows, kps, kds, z, (best, b_kp, b_kd), ref, ctx = _sweep("pid_map_thesis", {**LIMIT_10_5, **over}, opt)
    ratio = best / ref if ref else math.nan
    figures = {"best_over_reference": fig(LIMITED_RATIO, ratio, "-", "§4.1.4 'Current limitation', Fig. 4.18", ">=")}
    ctx.append(
        f"best cell F_err,int {best:.4g} N s at k_P {b_kp:g}, k_D {b_kd:g}; without PID "
        f"{ref if ref is None else f'{ref:.4g}'} N s"
    )
    stood, hop_ratio = _standing(rows, ref)
    ctx.append(
        f"{len(stood)} cells stand in a push that never reaches x_h+ (one of {STAND_S:g} s or more: the thesis' "
        "model had no stall timeout); the best of those that hop throughout "
        + (f"{hop_ratio:.3g} of no PID" if hop_ratio is not None else "-")
    )
    # where the error of the run without the PID comes from: the clamp, and the lift-off at the knee stop
    cfg, _ = _cfg(sp.full_base(), next(iter(sp.reference.values()), {"controller.pid.enabled": False}))
    tr = _run(cfg, MAP_S, sp.seed, sp.tare)
    push = tr.phase[1:] == PUSH
    err = np.abs(tr.f_des[1:] - tr.f_dt[1:]) * (tr.t[1] - tr.t[0]) * push
    clamped = float(np.mean(np.abs(tr.i_cmd[1:][push]) >= 0.999 * LIMIT_10_5["sim.study_i_max"]))
    at_stop = float(err[tr.phi[1:] >= cfg.testbed.phi_max].sum() / err.sum())
    variants = []
    for label, v_over in LIMITED_VARIANTS:
        *_, v_rows, _, _, _, _, v_ref, _ = _sweep("pid_map_thesis", {**LIMIT_10_5, **v_over, **over}, opt)
        v_ratio = _standing(v_rows, v_ref)[1]
        variants.append(f"{label} {'-' if v_ratio is None else f'{v_ratio:.2f}'}")
    best_stands = any(r.get(K_P) == b_kp and r.get(K_D) == b_kd for r in stood)
    note = (
        ("not reproduced" if ratio < LIMITED_RATIO else "reproduced")
        + f": without the PID the 10.5 A clamp binds in {clamped:.0%} of PUSH and the lift-off at the knee stop "
        f"adds {at_stop:.0%} of F_err,int; the PID (model I) brakes the carriage into that impact"
        + (" (the best cell stands, and the PID integrates a standing leg's error away)" if best_stands else "")
        + ". Ruled out as the cause (the best cell that hops throughout / no PID, run here): "
        + ", ".join(variants)
        + "; the thesis' own alternative values: study `alternatives`"
        + ("; --quick: every other grid value" if opt.quick else "")
    )
    return Outcome(figures, note, ctx, {"sweep": (sp, rows)})


# ------------------------------------------------------------------ 4b. the PID study, the thesis' own alternatives
def _alternative_factors(cfg) -> tuple:
    """(name, shipped label, alternative label, overrides, where the thesis has it) for each quantity the thesis
    gives two values for, or an equation whose literal reading differs from the shipped one."""
    from hopperd import config
    from hopperd.sweep.spec import flatten

    tb = cfg.testbed
    slack = cfg.drivetrain.r_p * math.asin(tb.x_hs / (2.0 * tb.l1))  # r_p phi0 / 2, (3.24) as printed
    friction = flatten(config.overlay(MFILE_PRESET), MFILE_PRESET)
    return (
        (
            "theta_T",
            f"{cfg.drivetrain.theta_t:g}",
            f"{THETA_T_PRINTED:g}",
            {"drivetrain.theta_t": THETA_T_PRINTED},
            "Table 3.8, m-file line 25 (the catalogue: 15 g cm^2)",
        ),
        (
            "eta_bs",
            f"{cfg.drivetrain.eta_bs:g}",
            f"{ETA_SPINDEL:g}",
            {"drivetrain.eta_bs": ETA_SPINDEL},
            "m-file line 35 eta_spindel, (3.6)'s 471 N (Table 3.9: 0.72)",
        ),
        ("friction", "tables", "m-file", friction, "m-file lines 38-43, 87-94 (Tables 3.9/3.10)"),
        (
            "slack",
            "0",
            f"{slack * 1e3:.1f}mm",
            {"sim.cable_slack": slack},
            "(3.24) as printed, carriage at 0: r_p phi0/2",
        ),
    )


def _standing_rate(tr) -> float | None:
    """F_err,int's rate [N s/s] while a push stands: over the pushes of STAND_S or more (ones that never reached
    x_h+), from STAND_S / 2 after the push began to its end (None: no push stood). Row 0 is the initial state."""
    from logs import analysis

    dt = tr.t[1] - tr.t[0]
    skip = int(round(0.5 * STAND_S / dt))
    f = tr.f_err_int[1:]
    rates = [
        (f[b - 1] - f[a + skip]) / ((b - 1 - a - skip) * dt)
        for a, b in analysis.pushes(tr.phase[1:])
        if (b - a) * dt >= STAND_S
    ]
    return float(np.median(rates)) if rates else None


def alternatives(over: dict, opt: Options) -> Outcome:
    """Every combination of the thesis' own alternative values (theta_T, eta_bs, friction, the cable's slack at t = 0)
    in the thesis' conditions (pid_map_thesis): the uncontrolled benchmark at 3 s and 5 s, Fig. 4.14's shape and
    Fig. 4.18's verdict, so the remaining differences of `pid_map` and `pid_map_limited` are measured against every
    reading the thesis allows, not only the shipped one."""
    from hopperd.sweep import spec as S

    sp = S.load("pid_map_thesis", extra_base=over)
    base = sp.full_base()
    ref_over = next(iter(sp.reference.values()), {"controller.pid.enabled": False})
    cfg0, _ = _cfg(base)
    factors = _alternative_factors(cfg0)
    rows: list[dict[str, Any]] = []
    ctx = ["the alternatives: " + "; ".join(f"{f[0]} {f[1]} or {f[2]} ({f[4]})" for f in factors)]
    for n, picks in enumerate(itertools.product((False, True), repeat=len(factors)), start=1):
        # the caller's overrides win, as in the other studies (a factor they set is then the same in both halves)
        combo = {k: v for pick, f in zip(picks, factors, strict=True) if pick for k, v in f[3].items()}
        label = f"{n}. " + " ".join(f"{f[0]} {f[2] if pick else f[1]}" for pick, f in zip(picks, factors, strict=True))
        cfg, _ = _cfg(base, combo, over, ref_over)
        tr = _run(cfg, EXAMPLE_S, sp.seed, sp.tare)
        if int(tr.fault[-1]):
            ctx.append(f"{label}: the run without the PID faulted ({tr.meta.get('fault_reason', '')}); left out")
            continue
        f3, f5 = _f_err_at(tr, MAP_S), float(tr.f_err_int[-1])
        stand = _standing_rate(tr)
        _, _, _, kps, kds, z, (best, b_kp, b_kd), _, _ = _sweep("pid_map_thesis", {**combo, **over}, opt)
        falls, worst, region = _map_checks(kps, kds, z, b_kp, b_kd)
        *_, (lbest, _, _), lref, _ = _sweep("pid_map_thesis", {**combo, **LIMIT_10_5, **over}, opt)
        r3, r5 = f3 / F_ERR_REF_3S, f5 / F_ERR_REF_5S
        shape = "/".join("y" if c else "n" for c in (falls, worst, region))
        shape_ok = falls and worst and region
        row: dict[str, Any] = {
            "n": n,
            "label": label,
            "r3": r3,
            "r5": r5,
            "growth": f5 / f3,
            "rate_3_5": (f5 - f3) / (EXAMPLE_S - MAP_S),
            "stand": stand,
            "shape": shape_ok,
            "limited": lbest / lref if lref else math.nan,
            "meets": shape_ok and REF_BAND[0] <= r3 <= REF_BAND[1] and REF_BAND[0] <= r5 <= REF_BAND[1],
        }
        rows.append(row)
        ctx.append(
            f"{label}: no PID {f3:.4g} / {f5:.4g} N s ({r3:.2f} / {r5:.2f} of the thesis'), 3-5 s "
            f"{row['rate_3_5']:.4g} N s/s"
            + (f", a push stood ({stand:.4g} N s/s)" if stand is not None else "")
            + f"; map shape {'yes' if row['shape'] else 'no'} ({shape}); 10.5 A best/no PID {row['limited']:.3g}"
        )
    standing = [r["stand"] for r in rows if r["stand"] is not None]
    figures = {
        "growth_max": fig(
            F_ERR_REF_5S / F_ERR_REF_3S,
            max((r["growth"] for r in rows), default=None),
            "-",
            "Table 4.2 / §4.1.4: F_err,int at 5 s over 3 s, without PID",
        ),
        "standing_rate": fig(
            F_ERR_RATE_3_5,
            float(np.median(standing)) if standing else None,
            "N s/s",
            "Table 4.2 / §4.1.4: (513.5 - 214) / 2 s; project: a push that stands, never reaching x_h+",
        ),
        "limited_best_over_reference_max": fig(
            LIMITED_RATIO,
            max((r["limited"] for r in rows), default=None),
            "-",
            "§4.1.4 'Current limitation', Fig. 4.18",
            ">=",
        ),
        "one_meets_fig4_14": fig(
            True,
            any(r["meets"] for r in rows),
            "check",
            f"Fig. 4.14's shape with both benchmarks within {REF_BAND[0]:g}-{REF_BAND[1]:g}x (issue 25)",
        ),
    }
    n_meet = sum(r["meets"] for r in rows)
    n_beat = sum(r["limited"] < LIMITED_RATIO for r in rows)
    note = (
        f"of the {len(rows)} combinations of the thesis' own alternatives {n_meet or 'none'} give both benchmarks "
        f"within {REF_BAND[0]:g}-{REF_BAND[1]:g}x with Fig. 4.14's shape, and in {n_beat} the PID beats no PID at "
        "10.5 A; by arithmetic, pushes that each add the same every T from t = 0 give F_err,int(5 s) at most about "
        f"2x F_err,int(3 s) (the thesis: {F_ERR_REF_5S / F_ERR_REF_3S:.2f}); a push that falls short of x_h+ and "
        "stands adds F_err,int at standing_rate" + ("; --quick: every other grid value" if opt.quick else "")
    )
    names = [str(r["n"]) for r in rows]
    plot = {
        "title": "the PID study under the thesis' own alternatives (bars: the numbered combinations of the context)",
        "panels": [
            {
                "ylabel": "no PID, 5 s / thesis",
                "bars": (names, [r["r5"] for r in rows]),
                "hlines": [(REF_BAND[0], "band"), (REF_BAND[1], "")],
            },
            {
                "ylabel": "10.5 A: best / no PID",
                "xlabel": "combination",
                "bars": (names, [r["limited"] for r in rows]),
                "hlines": [(LIMITED_RATIO, "thesis: >= 1")],
            },
        ],
    }
    return Outcome(figures, note, ctx, plot)


# ------------------------------------------------------------------ 5. the drive-train alone (Figs. 3.12, 3.13)
def drivetrain_sine(over: dict, opt: Options) -> Outcome:
    from sim_backend.physics.machine import SimMachine
    from sim_backend.physics.simulate import simulate

    def sine(efficiency: str):
        cfg, _ = _cfg(
            {
                "sim.friction.screw_model": "stribeck",
                "drivetrain.k_c": CABLE_UNHOOKED,
                "sim.friction.efficiency": efficiency,
            },
            over,
        )
        m = SimMachine(cfg)
        m.reset(x_bs=0.5 * (cfg.drivetrain.l_bs - cfg.drivetrain.carriage_length))  # mid-travel: no travel stop
        ticks, w = itertools.count(), 2.0 * math.pi * SINE_HZ * m.dt
        return cfg, simulate(cfg, lambda sample: SINE_I * math.sin(w * next(ticks)), SINE_S, machine=m)

    cfg, tr = sine(str(over.get("sim.friction.efficiency", "power_flow")))
    d = cfg.drivetrain
    _, by_dir = sine("direction")  # (3.20)'s direction-dependent efficiency
    speed = tr.v_bs * d.i_t * d.i_bs  # motor speed (3.1)
    travel = float(tr.x_bs.max() - tr.x_bs.min())
    figures = {"carriage_travel": fig(SINE_TRAVEL, travel, "m", "§3.2.3, Fig. 3.13")}
    ctx = [
        f"motor speed {speed.max():.4g} / {speed.min():.4g} rad/s (Fig. 3.12 prints no number), net drift "
        f"{tr.x_bs[-1] - tr.x_bs[0]:+.3g} m over {SINE_S:g} s",
        f"sim.friction.efficiency direction: net drift {by_dir.x_bs[-1] - by_dir.x_bs[0]:+.3g} m",
    ]
    note = (
        "the cable is unhooked by k_c = 1e-3 N/m; the carriage starts mid-travel, so the figure is the peak-to-peak "
        "travel (the rig drifted into its bed-stop, Fig. 3.13(b)); with (3.20)'s efficiency by the direction of "
        "movement the model drifts too, but into its travel stop, several times the thesis' 0.03 m"
    )
    return Outcome(
        figures,
        note,
        ctx,
        {
            "title": f"drive-train alone: {SINE_I:g} A at {SINE_HZ:g} Hz (Figs. 3.12/3.13)",
            "panels": [
                {"ylabel": "motor speed [rad/s]", "lines": [(tr.t, speed, "", "-")]},
                {"ylabel": "x_bs [m]", "xlabel": "t [s]", "lines": [(tr.t, tr.x_bs, "", "-")]},
            ],
        },
    )


# ------------------------------------------------------------------ 6. lift-off leg length (Fig. 5.2)
def _liftoffs(tr, min_contact: float = 0.01) -> np.ndarray:
    """Ticks where the ground force drops to zero after at least `min_contact` s on the ground."""
    on = tr.f_grf > 0.0
    edges = np.flatnonzero(on[:-1] & ~on[1:]) + 1
    starts = np.flatnonzero(~on[:-1] & on[1:]) + 1
    dt = tr.t[1] - tr.t[0]
    keep = [e for e in edges if (s := starts[starts < e]).size == 0 or (e - s[-1]) * dt >= min_contact]
    return np.array(keep, dtype=int)


def liftoff(over: dict, opt: Options) -> Outcome:
    cfg, _ = _cfg(IDEAL_LEG, {"controller.delta_w": DW_LIFTOFF}, over)
    tr = _run(cfg, LIFTOFF_S)
    ll = tr.x_h - tr.x_f
    k = _liftoffs(tr)
    at = ll[k] if len(k) else np.array([math.nan])
    figures = {"l_leg_liftoff": fig(L_LIFTOFF, float(np.mean(at)), "m", "§5.1.2, Fig. 5.2(b)")}
    ctx = [
        f"{len(k)} lift-offs, l_leg {np.min(at):.4g}-{np.max(at):.4g} m; the knee stop is at L_max = "
        f"{cfg.testbed.l_max:.4g} m"
    ]
    note = (
        "the hip stop stays in (the thesis turned it off only for Fig. 5.3); lift-off is read where the ground "
        "force first reaches zero"
    )
    plot = {
        "title": f"GRF against leg length, ideal leg, friction off, ΔW = {DW_LIFTOFF:g} J (Fig. 5.2b)",
        "panels": [
            {
                "ylabel": "F_GRF [N]",
                "xlabel": "l_leg = x_h - x_f [m]",
                "lines": [(ll, tr.f_grf, "segmented leg", "-")],
                "vlines": [(L_LIFTOFF, "thesis 0.43 m")],
            }
        ],
    }
    return Outcome(figures, note, ctx, plot)


# ------------------------------------------------------------------ 7. ΔW for stable hopping (§5.1.3)
def _steady(tr, hs, duration: float) -> bool:
    """Hopping that lasts: no stall timeout, at least three hops, and one taking off in the run's last two seconds."""
    return int(tr.stall_count[-1]) == 0 and len(hs) >= 3 and hs[-1].t_takeoff >= duration - 2.0


def delta_w(over: dict, opt: Options) -> Outcome:
    rungs = {"ideal_leg": IDEAL_LEG, "test_bed": {}}
    found, lines, ctx = {}, [], []
    for rung, base in rungs.items():
        clear, ok = [], []
        for dw in DW_LIST:
            cfg, _ = _cfg(base, over, {"controller.delta_w": dw})
            tr = _run(cfg, DW_S)
            hs = _hops(tr, cfg)
            ok.append(_steady(tr, hs, DW_S))
            clear.append(max((h.clearance for h in hs), default=0.0))
        found[rung] = next((dw for dw, s in zip(DW_LIST, ok, strict=False) if s), math.nan)
        ctx.append(
            f"{rung}: steady at ΔW " + ", ".join(f"{dw:g}" for dw, s in zip(DW_LIST, ok, strict=False) if s) + " J"
        )
        lines.append((np.array(DW_LIST), np.array(clear), rung, "o-"))
    figures = {
        "ideal_leg_min_delta_w": fig(DW_IDEAL, found["ideal_leg"], "J", "§5.1.3 (segmented leg, no friction)"),
        "test_bed_min_delta_w": fig(DW_BED, found["test_bed"], "J", "§5.1.3 ('at least', on the rig)", ">="),
    }
    note = (
        f"the project's figure is the smallest ΔW of {', '.join(f'{x:g}' for x in DW_LIST)} J that hops "
        "steadily for 5 s; the thesis' 1 J is the value it used and its 5 J was found on the rig, not a search"
    )
    return Outcome(
        figures,
        note,
        ctx,
        {
            "title": "ΔW against the highest foot clearance (steady: §5.1.3)",
            "panels": [
                {
                    "ylabel": "max foot clearance [m]",
                    "xlabel": "ΔW [J]",
                    "lines": lines,
                    "vlines": [(DW_IDEAL, "thesis ideal 1 J"), (DW_BED, "thesis rig 5 J")],
                }
            ],
        },
    )


# ------------------------------------------------------------------ 8. chapter 2 (and its chapter-3 constants)
def chapter2(over: dict, opt: Options) -> Outcome:
    from control import laws

    cfg, _ = _cfg(over)
    tb, ctl, d = cfg.testbed, cfg.controller, cfg.drivetrain
    k = laws.k_for_hop_height(0.1, tb.m1, tb.g, ctl.l0, ctl.x0, 0.0)  # any k with a positive hop height
    red = laws.hop_height_template(k, tb.m1, tb.g, ctl.l0, ctl.x0, tb.m4) / laws.hop_height_template(
        k, tb.m1, tb.g, ctl.l0, ctl.x0, 0.0
    )
    figures = {
        "dh_reduction": fig(DH_REDUCTION, red, "-", "§2.2.1, eq. (2.41), m = m1, m4 of Table 3.1"),
        "m2": fig(M2, tb.m2, "kg", "Table 3.1 (rho_al l1 w1 h1)"),
        "f_dt_max": fig(F_DT_M, ctl.i_max / laws.amps_per_newton(d), "N", "Table 3.4, eq. (3.6) = (4.8)"),
    }
    note = (
        "(3.6) with Table 3.2/3.9's eta_bs = 0.72 gives the project's force; the thesis' 471 N needs eta_bs ≈ 0.85 "
        "(the ideal eta_h); the eigen-frequency of (2.36)/Fig. 2.13 has no printed number and no project function"
    )
    names = list(figures)
    return Outcome(
        figures,
        note,
        [],
        {
            "title": "chapters 2-3 closed-form checks: project / thesis",
            "panels": [
                {
                    "ylabel": "project / thesis",
                    "bars": (names, [figures[n]["ratio"] or math.nan for n in names]),
                    "hlines": [(1.0, "")],
                }
            ],
        },
    )


STUDIES = {
    s.name: s
    for s in (
        Study(
            "hopping",
            "Table 4.1 hopping on the rig model, ΔW 5 J: peak P_M, current at the limit, GRF, stalls",
            hopping,
        ),
        Study("pid_examples", "Figs. 4.13/4.15/4.17: the force-PID examples in the thesis' conditions", pid_examples),
        Study(
            "pid_map", "Fig. 4.14: F_err,int over k_P x k_D (spec pid_map_thesis): optimum, benchmarks, checks", pid_map
        ),
        Study(
            "pid_map_limited", "Fig. 4.18: the thesis-conditions map at 10.5 A: best PID cell / no PID", pid_map_limited
        ),
        Study(
            "alternatives",
            "Figs. 4.14/4.18 and the benchmarks under every combination of the thesis' own alternative values",
            alternatives,
        ),
        Study(
            "drivetrain_sine",
            "Figs. 3.12/3.13: the drive-train alone, 3.5 A at 1 Hz for 10 s: carriage travel",
            drivetrain_sine,
        ),
        Study("liftoff", "Fig. 5.2 / §5.1.2: leg length at lift-off of the ideal leg, ΔW 1 J", liftoff),
        Study("delta_w", "§5.1.3: the smallest ΔW that hops steadily, ideal leg and rig model", delta_w),
        Study("chapter2", "closed-form checks of chapters 2-3 with printed numbers: (2.41), m2, (3.6)", chapter2),
    )
}
