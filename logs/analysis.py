"""Hop analysis of a run: per-hop metrics from x_h, x_f, forces and controller terms; summary, CSV.

A hop runs from one take-off to the next. Take-off is the first sample with the foot above
`contact_height` after at least `min_contact` s on the ground; touch-down the first sample
back below it. Works on any dict of equal-length arrays (a recording's `/state`, or a
simulator trace), so the same numbers come out of both.
"""

from __future__ import annotations

import csv
import math
from dataclasses import asdict, dataclass, fields

import numpy as np


@dataclass
class Hop:
    index: int
    t_takeoff: float  # [s]
    t_touchdown: float  # [s]
    flight_time: float  # [s]
    contact_time: float  # [s] ground contact before this take-off
    apex_x_h: float  # [m] highest hip during the flight
    clearance: float  # [m] highest foot during the flight
    period: float  # [s] take-off to next take-off (nan for the last hop)
    frequency: float  # [1/s]
    peak_grf: float  # [N] during the contact before this take-off
    peak_f_cable: float  # [N] over the hop
    work_tau: float  # [J] work of the commanded knee torque over the hop, ∫ τ dφ
    f_err_int: float  # [N s] figure of merit (4.12) accumulated over the hop


def _edges(on_ground: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.diff(on_ground.astype(np.int8))
    takeoffs = np.nonzero(d == -1)[0] + 1
    touchdowns = np.nonzero(d == 1)[0] + 1
    return takeoffs, touchdowns


def hops(
    state: dict[str, np.ndarray], contact_height: float = 0.002, min_contact: float = 0.01, min_flight: float = 0.01
) -> list[Hop]:
    """Per-hop metrics. Needs `t`, `x_h`, `x_f`; uses `f_grf`, `f_dt`, `tau`, `phi`, `f_err_int` when present."""
    t = np.asarray(state["t"], float)
    x_h = np.asarray(state["x_h"], float)
    x_f = np.asarray(state["x_f"], float)
    n = len(t)
    if n < 3:
        return []
    nan = np.full(n, np.nan)
    f_grf = np.asarray(state.get("f_grf", nan), float)
    f_dt = np.asarray(state.get("f_dt", state.get("f_cable", nan)), float)
    tau = np.asarray(state.get("tau", nan), float)
    phi = np.asarray(state.get("phi", nan), float)
    f_err = np.asarray(state.get("f_err_int", nan), float)
    ground = x_f <= contact_height
    takeoffs, touchdowns = _edges(ground)
    out: list[Hop] = []
    last_td = 0
    for _k, i0 in enumerate(takeoffs):
        after = touchdowns[touchdowns > i0]
        if len(after) == 0:
            break  # still in the air at the end of the data
        i1 = int(after[0])
        prev_td = touchdowns[touchdowns < i0]
        c0 = int(prev_td[-1]) if len(prev_td) else last_td
        contact = t[i0] - t[c0] if len(prev_td) else float("nan")
        flight = t[i1] - t[i0]
        if flight < min_flight or (len(prev_td) and contact < min_contact):
            continue
        nxt = takeoffs[takeoffs > i1]
        i2 = int(nxt[0]) if len(nxt) else n - 1
        period = t[i2] - t[i0] if len(nxt) else float("nan")
        seg = slice(i0, i2 + 1)
        dphi = np.diff(phi[seg])
        work = float(np.nansum(0.5 * (tau[seg][1:] + tau[seg][:-1]) * dphi)) if len(dphi) else float("nan")
        out.append(
            Hop(
                index=len(out),
                t_takeoff=float(t[i0]),
                t_touchdown=float(t[i1]),
                flight_time=float(flight),
                contact_time=float(contact),
                apex_x_h=float(np.max(x_h[i0 : i1 + 1])),
                clearance=float(np.max(x_f[i0 : i1 + 1])),
                period=float(period),
                frequency=float(1.0 / period) if period == period and period > 0 else float("nan"),
                peak_grf=float(np.nanmax(f_grf[c0 : i0 + 1]))
                if np.isfinite(f_grf[c0 : i0 + 1]).any()
                else float("nan"),
                peak_f_cable=float(np.nanmax(f_dt[seg])) if np.isfinite(f_dt[seg]).any() else float("nan"),
                work_tau=work,
                f_err_int=float(f_err[i2] - f_err[i0]) if np.isfinite(f_err[[i0, i2]]).all() else float("nan"),
            )
        )
        last_td = i1
    return out


def stalls(state: dict[str, np.ndarray]) -> int | None:
    """PUSH phases that ended in the stall timeout over the data (the controller's `stall_count`); None without it."""
    c = state.get("stall_count")
    if c is None or len(c) == 0:
        return None
    c = np.asarray(c, float)
    c = c[np.isfinite(c)]
    d = np.diff(c)
    return int(d[d > 0].sum())  # the count restarts at each start(): add up its rises


def pushes(phase: np.ndarray) -> list[tuple[int, int]]:
    """(first, last + 1) sample of each PUSH in the controller's `phase` column (control.row.PUSH); a PUSH still on
    at the end runs to the last sample."""
    from control.row import PUSH

    on = np.r_[False, np.asarray(phase) == PUSH, False]
    d = np.diff(on.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def summary(hs: list[Hop], state: dict[str, np.ndarray] | None = None) -> dict:
    """Mean and spread of each hop metric; with `state`, also the stall timeouts of the run."""
    n_stalls = stalls(state) if state is not None else None
    if not hs:
        return {"hops": 0} if n_stalls is None else {"hops": 0, "stalls": n_stalls}

    def stat(name):
        v = np.array([getattr(h, name) for h in hs], float)
        v = v[np.isfinite(v)]
        return (float(v.mean()), float(v.std())) if len(v) else (float("nan"), float("nan"))

    s = {"hops": len(hs)} if n_stalls is None else {"hops": len(hs), "stalls": n_stalls}
    for name in (
        "apex_x_h",
        "clearance",
        "flight_time",
        "contact_time",
        "frequency",
        "peak_grf",
        "peak_f_cable",
        "work_tau",
        "f_err_int",
    ):
        s[f"{name}_mean"], s[f"{name}_std"] = stat(name)
    return s


def format_table(hs: list[Hop]) -> str:
    head = (
        f"{'hop':>4} {'t_off[s]':>9} {'flight[s]':>9} {'contact[s]':>10} {'apex[m]':>8} {'clear[m]':>8} "
        f"{'f[Hz]':>6} {'GRF[N]':>7} {'F_c[N]':>7} {'W[J]':>7}"
    )
    lines = [head]
    for h in hs:
        lines.append(
            f"{h.index:>4} {h.t_takeoff:9.3f} {h.flight_time:9.3f} {h.contact_time:10.3f} {h.apex_x_h:8.4f} "
            f"{h.clearance:8.4f} {h.frequency:6.2f} {h.peak_grf:7.1f} {h.peak_f_cable:7.1f} {h.work_tau:7.2f}"
        )
    return "\n".join(lines)


def write_csv(hs: list[Hop], path) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[fl.name for fl in fields(Hop)])
        w.writeheader()
        for h in hs:
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in asdict(h).items()})
