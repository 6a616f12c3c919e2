"""`hopperd selftest`: the hardware-in-the-loop scenarios, judged on the MCAP recording afterwards.

Each scenario starts the real daemon with the serial backend against the DAQ-bridge firmware's host build
(which runs the plant in its own process), the recorder on, and drives it over the socket as an
operator would. The verdict comes from the recording, not from internal state. `tests/hil/` runs
the same scenarios under pytest, in both forms:

- real time (the default; the lab PC): the board on its own clock. The limits are the rig's where
  this host holds them, else widened to its own measured jitter, said at the start
  (harness.wallclock_limits); loop overruns are judged against cyclictest run beside the scenario,
  and a timing FAULT the host's own stall explains is a SKIP naming both figures.
- `--lockstep` (virtual time): the board advances one period per COMMAND frame
  (sim_backend.devices.daq_bridge_lockstep), so the daemon, the protocol bytes, the firmware and the
  plant are judged exactly, on any machine: no limit is widened, nothing is skipped.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from control.row import PUSH, Mode
from hopperd import config as cfgmod
from hopperd import timing
from hopperd.client import DaemonError
from hopperd.tools import hostjitter
from hopperd.tools.harness import Faulted, wallclock_limits
from hopperd.tools.selftest_rig import (
    BRIDGE,
    CLOCK,
    MYRIO_SETS,
    RIGS,
    ConsoleWatcher,
    Result,
    Rig,
    consecutive,
    fault_causes,
    fault_summary,
    running,
    state,
)
from logs import analysis

MODE_RUNNING, MODE_ESTOP, MODE_FAULT = Mode.RUNNING, Mode.ESTOP, Mode.FAULT
# The host reference of the scenario running now: cyclictest beside it, started and judged by run().
_host = hostjitter.AlongsideAll(-1, 0)
# With the thesis' defaults the full machine rarely reaches x_h+ (above the stretched leg), so PUSH
# ends by the stall timeout, and the descent in FALL is bimodal: a quick fall (hops every 2.5 s, apex
# within ~1-2 %) or a slow creep against the screw's static friction (every ~3.3 s, apex within ~12 %).
# Both are the plant, not the loop; the bound catches a run that is not hopping steadily at all.
APEX_SPREAD = 0.15
GROUND_STEP = 0.02  # [m] the ground's step under the hopping leg (up, then back down to where it was)


def hopping_30s(work: Path) -> Result:
    rig = Rig(work)
    try:
        with ConsoleWatcher(rig.d.socket) as console:
            rig.begin("selftest: 30 s hopping")
            rig.hop_for(30.0)
            rec = rig.finish()
    finally:
        rig.close()
    tui_ok = not console.error and "RUNNING" in console.modes and console.phases == {0, 1} and console.rate() >= 20
    st = state(rec)
    ok_seq, gaps = consecutive(st)
    run = running(st)
    hops = analysis.hops(run)
    apex = np.array([h.apex_x_h for h in hops])
    late = apex[2:] if len(apex) > 3 else apex
    spread = float((late.max() - late.min()) / late.mean()) if len(late) else float("inf")
    # Overruns are judged over the hopping run itself (the rows in RUNNING); those of the rest of the
    # recording (start-up, homing, stopping) are reported with the mode they fell in.
    ov = np.diff(st["overruns"], prepend=st["overruns"][0]) > 0
    overruns = int(np.sum(ov & (st["mode"] == MODE_RUNNING)))
    other = {
        Mode(int(m)).name: int(n)
        for m, n in zip(*np.unique(st["mode"][ov], return_counts=True), strict=False)
        if int(m) != MODE_RUNNING
    }
    wake = st["wake_us"][st["mode"] == MODE_RUNNING]
    compute = st["compute_us"][st["mode"] == MODE_RUNNING]
    faulted = bool((st["mode"] == MODE_FAULT).any())
    if CLOCK["wallclock"]:
        ok_overruns, overrun_verdict = hostjitter.judge_overruns(
            overruns, _host.stop(), 1e6 / cfgmod.load().loop.rate_hz
        )
    else:  # the board waited for every tick: a late one delayed the run, never the physics
        ok_overruns, overrun_verdict = True, f"virtual time: {overruns} late ticks (warnings, the board waited)"
    ok = ok_seq and not faulted and ok_overruns and len(hops) >= 8 and spread < APEX_SPREAD and tui_ok
    others = f" (outside the run: {', '.join(f'{n} in {m}' for m, n in other.items())})" if other else ""
    return Result(
        "hopping_30s",
        ok,
        f"{len(hops)} hops, apex {late.mean() if len(late) else 0:.4f} m "
        f"(spread {100 * spread:.2f} % after the 2nd), {overrun_verdict}{others}, lost rows {gaps}; "
        f"wake p99 {np.percentile(wake, 99):.0f} us max {wake.max():.0f} us, compute p99 "
        f"{np.percentile(compute, 99):.0f} us max {compute.max():.0f} us; console attached: saw "
        f"{'/'.join(sorted(console.modes - {'?'}))} at {console.rate():.0f} Hz"
        + (f" ({console.error})" if console.error else "")
        + fault_summary(rec),
        {"hops": len(hops), "apex_spread": spread, "overruns": overruns, "lost_rows": gaps},
        causes=fault_causes(rec),
    )


def _estop_when(work: Path, name: str, cond, what: str) -> Result:
    rig = Rig(work)
    try:
        rig.begin(f"selftest: {name}")
        rig.hop_for(1.0)
        # a FAULT before the moment came ends the wait at once (it is reported below, not waited out)
        rig.d.wait_for(
            lambda: (st := rig.d.status())["mode"] != "RUNNING" or cond(st["telemetry"]), 30, what, poll=0.001
        )
        if rig.d.status()["mode"] != "RUNNING":
            mode, rec = rig.end()
            return Result(
                name,
                False,
                f"the run ended in {mode} before the e-stop could be given" + fault_summary(rec),
                causes=fault_causes(rec),
            )
        rig.d.call("estop")
        rig.d.wait_mode("ESTOP", 2)
        dev = rig.d.wait_for(lambda: abs((x := rig.d.status()["device"])["i_act"]) < 0.05 and x, 3, "current gone")
        rig.d.call("reset")
        rig.d.wait_mode("IDLE", 5)
        rec = rig.finish()
    finally:
        rig.close()
    st = state(rec)
    applied = np.flatnonzero(np.diff(st["estop"]) > 0)
    if len(applied) == 0:
        return Result(name, False, "the recording has no e-stop in it", causes=fault_causes(rec))
    k = int(applied[0]) + 1  # the tick that applied the e-stop
    phase_at = int(st["phase"][k - 1])
    in_flight = bool(st["x_f"][k - 1] > 0.002)
    after = st["i_set"][k : k + 500]
    zero_after = bool(np.all(after == 0.0)) and bool(np.all(st["enable"][k : k + 500] == 0))
    idle = np.flatnonzero(st["mode"][k:] == 0)  # the explicit reset (ESTOP -> IDLE)
    end = k + int(idle[0]) if len(idle) else len(st["mode"])
    latched = bool(end > k + 1 and np.all(st["mode"][k:end] == MODE_ESTOP))
    ok = zero_after and latched and not dev["drive_enabled"]
    return Result(
        name,
        ok,
        f"e-stop at t = {st['t'][k]:.3f} s in {'PUSH' if phase_at == PUSH else 'FALL'}"
        f"{' (foot in the air)' if in_flight else ''}; current 0 and drive off from that tick on: "
        f"{zero_after}; latched: {latched}",
        {"phase": phase_at, "in_flight": in_flight},
        causes=fault_causes(rec),
    )


def estop_mid_push(work: Path) -> Result:
    return _estop_when(work, "estop_mid_push", lambda t: t["phase"] == PUSH and t["i_cmd"] > 3.0, "mid-push")


def estop_mid_flight(work: Path) -> Result:
    return _estop_when(work, "estop_mid_flight", lambda t: t["x_f"] > 0.004, "flight")


def supply_sag(work: Path) -> Result:
    rig = Rig(work)
    try:
        rig.begin("selftest: supply sag")
        rig.hop_for(3.0)
        t_sag = rig.t()
        rig.d.call("inject", name="sag", value=0.5)
        rig.hop_for(3.0)  # the loop keeps ticking (and the recording running) even if it faults
        rig.d.call("inject", name="sag", value=1.0)
        _, rec = rig.end()
    finally:
        rig.close()
    st = state(rec)
    during = (st["t"] > t_sag + 0.005) & (np.abs(st["i_set"]) > 2.0) & (st["mode"] == MODE_RUNNING)
    ratio = float(np.median(st["i_meas"][during] / st["i_set"][during])) if during.any() else float("nan")
    faulted = bool((st["mode"] == MODE_FAULT).any())
    events = [e["message"] for e in rec.events() if e["kind"] == "fault"]
    safe = (
        np.all(np.abs(st["i_set"]) <= 10.5 + 1e-9)
        and np.all(st["x_h"] < 0.7)
        and (not faulted or all("monitor" in m or "current" in m for m in events))
    )
    ok = bool(safe) and (faulted or 0.35 < ratio < 0.65)
    how = f"faulted: {events[0]}" if faulted else f"kept hopping at measured/set current {ratio:.2f}"
    return Result(
        "supply_sag",
        ok,
        f"sag to 50 % recorded (measured/set {ratio:.2f}); {how}",
        {"ratio": ratio, "faulted": faulted},
        causes=fault_causes(rec),
    )


def imu_spike_storm(work: Path) -> Result:
    rig = Rig(work)
    try:
        rig.begin("selftest: IMU spike storm")
        rig.hop_for(3.0)
        rig.d.call("inject", name="spike_storm", value=True)
        rig.hop_for(3.0)
        rig.d.call("inject", name="spike_storm", value=False)
        rig.hop_for(1.0)
        mode, rec = rig.end()
    finally:
        rig.close()
    st = state(rec)
    spikes = int(np.sum(st["imu_spike"] > 0))
    run = running(st)
    x_h_ok = bool(np.all((run["x_h"] > 0.15) & (run["x_h"] < 0.7)))
    faults = [e["message"] for e in rec.events() if e["kind"] == "fault"]
    # Safe either way: hopping on through the storm, or a plausibility fault (current 0) if the estimate went wrong.
    safe = mode == "RUNNING" or (
        faults and "out of range" in faults[0] and bool(np.all(st["i_set"][st["mode"] == MODE_FAULT] == 0))
    )
    ok = bool(safe) and spikes > 20 and x_h_ok
    return Result(
        "imu_spike_storm",
        ok,
        f"{spikes} spike samples rejected, x_h estimate stayed in range: {x_h_ok}, "
        f"mode after the storm {mode}" + (f" ({faults[0]})" if faults else ""),
        {"spikes": spikes},
        causes=fault_causes(rec),
    )


def ground_steps(work: Path) -> Result:
    """The ground steps up by GROUND_STEP under the hopping leg, and later back down: recovery from both in one run."""
    rig = Rig(work)
    try:
        rig.begin(f"selftest: ground step {GROUND_STEP:+.2f} m and back")
        rig.hop_for(9.0)  # three hops or more: the first is dropped, the rest are the undisturbed apex
        t_up = rig.t()
        rig.d.call("inject", name="ground_height", value=GROUND_STEP)
        rig.hop_for(12.0)  # four hops or more after each step: recovery is judged within five
        t_down = rig.t()
        rig.d.call("inject", name="ground_height", value=0.0)
        rig.hop_for(12.0)
        mode, rec = rig.end()
    finally:
        rig.close()
    st = running(state(rec))
    # contact is judged against the ground under the foot, which moved at t_up and back at t_down
    ground = np.where((st["t"] >= t_up) & (st["t"] < t_down), GROUND_STEP, 0.0)
    hs = analysis.hops(dict(st, x_f=st["x_f"] - ground))
    before = np.array([h.apex_x_h for h in hs if h.t_takeoff < t_up])[1:]
    ref = float(before.mean()) if len(before) else float("nan")
    figures, says, ok = {}, [], mode == "RUNNING"
    for what, t0, t1, height in (("up", t_up, t_down, GROUND_STEP), ("down", t_down, np.inf, 0.0)):
        after = [h.apex_x_h for h in hs if t0 <= h.t_takeoff < t1]
        # the leg stands on ground `height` above the first: compare the apex above the ground
        rel = [(a - height - ref) / ref for a in after]
        within = next((i for i, r in enumerate(rel) if abs(r) <= 0.10), None)
        ok = ok and len(after) >= 2
        says.append(
            f"step {what}: {len(after)} hops, "
            + (
                f"back within 10 % of the undisturbed apex at hop {within + 1}"
                if within is not None and within < 5
                else "not back within 10 % in 5 hops: apex deviations "
                f"{', '.join(f'{100 * r:+.1f} %' for r in rel[:5])}"
            )
        )
        figures[what] = {"recovered_at_hop": within, "deviations": rel[:5]}
    return Result(
        "ground_steps",
        ok,
        f"{len(before)} hops before; {'; '.join(says)}; mode at the end {mode}" + fault_summary(rec),
        figures,
        causes=fault_causes(rec),
    )


def _killable_rig(work: Path, note: str) -> tuple[Rig, Path]:
    """A rig whose socket directory holds the bridge device's status file (it outlives a killed daemon), hopping."""
    sock_dir = Path(work) / "run"
    sock_dir.mkdir(parents=True, exist_ok=True)
    rig = Rig(work, socket_dir=sock_dir)
    rig.begin(note)
    rig.hop_for(2.0)
    return rig, sock_dir / "bridge-status.json"


def _not_hopping(name: str, before: dict) -> Result | None:
    """The kill scenarios' precondition (the leg hopping, the drive enabled); a failed Result when it fails."""
    if before["mode"] == "RUNNING" and before["device"]["drive_enabled"]:
        return None
    return Result(
        name,
        False,
        f"not killed while hopping: the run was in {before['mode']} "
        f"(drive enabled: {bool(before['device']['drive_enabled'])}) before the kill"
        + (f"; FAULT: {before['fault_reason']}" if before["fault_reason"] else ""),
        causes=(before["fault_cause"],) if before.get("fault_cause") else (),
    )


def _device_status(status_file: Path) -> dict | None:
    """The bridge device's last report, or None while there is none (or it is being replaced)."""
    try:
        return json.loads(status_file.read_text())
    except (OSError, ValueError):
        return None


def sigkill_and_restart(work: Path) -> Result:
    rig, status_file = _killable_rig(work, "selftest: daemon SIGKILL")
    sock_dir = status_file.parent
    try:
        before = rig.d.status()  # the precondition: the leg hopping, the drive enabled, at the kill
        wd = rig.d.in_force().hal.serial.watchdog_timeout  # the rig's, or on the wall clock the host-adapted one
        t_kill = time.monotonic()
        os.kill(rig.d.proc.pid, signal.SIGKILL)
        rig.d.proc.wait(10)
    finally:
        rig.close()
    refused = _not_hopping("sigkill_and_restart", before)
    if refused is not None:
        return refused

    def device_safe():
        s = _device_status(status_file)
        if s is None:
            return None
        return (
            s
            if (not s["host_alive"] and s["watchdog_tripped"] and not s["drive_enabled"] and abs(s["i_act"]) < 0.05)
            else None
        )

    deadline = time.monotonic() + 5
    dev = None
    while dev is None and time.monotonic() < deadline:
        dev = device_safe()
        time.sleep(0.02)
    t_safe = time.monotonic() - t_kill
    rig2 = Rig(work / "restart", socket_dir=sock_dir)
    try:
        mode = rig2.d.status()["mode"]
        try:
            rig2.d.home()
        except (Faulted, DaemonError):  # said with the restarted daemon's reason and cause (the SKIP rule's)
            pass
        st2 = rig2.d.status()
        homed = st2["mode"] + (f" (FAULT: {st2['fault_reason']})" if st2["fault_reason"] else "")
    finally:
        rig2.close()
    since = dev["watchdog_trip_since"] if dev else float("nan")
    applied = int(dev["commands_applied_after_host_gone"]) if dev else -1
    # the drive off one watchdog timeout after the last sample the dead host answered (board time), plus at most
    # one period of the board's timer interrupt (0.1 ms); a bridge on its own clock (the myRIO program) adds its loop's
    # own measured stall around the trip (trip_program_stall), which its board time includes
    stall = max(0.0, dev.get("trip_program_stall", 0.0)) if dev else 0.0
    own = f" + {1e3 * stall:.1f} ms of its own stall" if stall else ""
    ok = dev is not None and since <= wd + 0.1e-3 + stall + 1e-9 and mode == "IDLE" and homed == "READY"
    return Result(
        "sigkill_and_restart",
        ok,
        f"after SIGKILL of the daemon the bridge watchdog disabled the drive: "
        f"{dev is not None} ({1e3 * since:.1f} ms board time after the last sample the host answered, "
        f"limit {1e3 * wd:.1f} + 0.1 ms{own}; current gone {t_safe:.2f} s wall time after the kill; commands "
        f"applied after the host was found gone: {applied}); restart: {mode}, homes to {homed}",
        {"seconds_to_safe": t_safe, "watchdog_trip_since": since, "applied_after_gone": applied},
        causes=(st2["fault_cause"],) if st2.get("fault_cause") else (),
    )


def bridge_sigkill(work: Path) -> Result:
    """The myRIO's bridge program SIGKILLed while the leg hops: it runs no handler and its enable output stays high;
    the heartbeat gate drops enable at the ESCON within its monostable time, and the daemon, whose samples stop,
    faults on the lost link."""
    rig, status_file = _killable_rig(work, "selftest: bridge SIGKILL")
    try:
        before = rig.d.status()
        refused = _not_hopping("bridge_sigkill", before)
        if refused is not None:
            return refused
        t_kill = time.monotonic()
        os.kill(int(before["device"]["bridge_pid"]), signal.SIGKILL)

        def device_safe():
            s = _device_status(status_file)
            return (
                s
                if s is not None and (not s["drive_enabled"] and abs(s["i_act"]) < 0.05 and s["t_mono"] > t_kill)
                else None
            )

        dev = rig.d.wait_for(device_safe, 5, "the drive off at the ESCON")
        t_safe = time.monotonic() - t_kill
        st = rig.d.wait_for(lambda: (s := rig.d.status())["mode"] == "FAULT" and s, 10, "the daemon's FAULT")
    finally:
        rig.close()
    cut = dev["gate_cut_after_edge"]
    t_w = dev["t_heartbeat"]
    # the gate's monostable time after the last edge, plus the rig's period (1 ms) and how late the period that saw it
    ok = dev["enable_line"] == 1.0 and t_w <= cut <= t_w + 1e-3 + dev["gate_cut_late"]
    return Result(
        "bridge_sigkill",
        ok,
        f"after SIGKILL of the bridge program its enable line stayed {'high' if dev['enable_line'] else 'low'}; the "
        f"heartbeat gate cut enable {1e3 * cut:.2f} ms after the last edge (t_W {1e3 * t_w:.1f} ms + 1 ms period + "
        f"{1e3 * dev['gate_cut_late']:.2f} ms the rig's period was late); current gone {t_safe:.2f} s after the "
        "kill; the daemon: "
        f"{st['mode']} ({st['fault_reason']})",
        {"gate_cut_after_edge": cut, "seconds_to_safe": t_safe},
        causes=(st["fault_cause"],) if st.get("fault_cause") else (),
    )


SCENARIOS = {
    "hopping_30s": hopping_30s,
    "estop_mid_push": estop_mid_push,
    "estop_mid_flight": estop_mid_flight,
    "supply_sag": supply_sag,
    "imu_spike_storm": imu_spike_storm,
    "ground_steps": ground_steps,
    "sigkill_and_restart": sigkill_and_restart,
}
# Through the myRIO bridge (`--myrio`): the scenarios the myRIO program runs, and the SIGKILL of the program itself.
MYRIO_SCENARIOS = {
    "hopping_30s": hopping_30s,
    "estop_mid_push": estop_mid_push,
    "sigkill_and_restart": sigkill_and_restart,
    "bridge_sigkill": bridge_sigkill,
}


def run(name: str, work: Path, lockstep: bool = False, myrio: bool = False) -> Result:
    """One scenario. On the wall clock with cyclictest beside it: a failure caused by a timing FAULT while
    the host itself stalled longer than the timing limit in force is not the daemon's: it is reported as a
    SKIP, both figures named (on the lab PC it must not happen). In virtual time (`lockstep`) the verdict
    stands as it is. `myrio`: through the myRIO program under qemu (MYRIO_SCENARIOS; wall clock only: the program
    runs on its own clock, as on the myRIO)."""
    global _host
    if myrio and lockstep:
        raise ValueError("the myRIO bridge runs on its own clock: its scenarios are on the wall clock, not --lockstep")
    scenarios = MYRIO_SCENARIOS if myrio else SCENARIOS
    if name not in scenarios:
        raise ValueError(f"unknown scenario {name!r}{' for the myRIO' if myrio else ''}: {', '.join(scenarios)}")
    BRIDGE["sets"] = MYRIO_SETS if myrio else ()
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    lp = cfgmod.load().loop
    CLOCK["wallclock"] = not lockstep
    # the emulated bridge runs on the other CPUs at the loop's priority - 10 (rt_setup.device_realtime);
    # in virtual time nothing is judged against the host, so nothing runs beside the scenario
    _host = hostjitter.AlongsideAll(lp.cpu, lp.rt_priority, sorted(os.sched_getaffinity(0)), lp.rt_priority - 11)
    RIGS.clear()
    with contextlib.nullcontext() if lockstep else _host:
        try:
            r = scenarios[name](work)
        except Exception as exc:  # noqa: BLE001 - a scenario that breaks is a failed scenario, with the reason
            text = str(exc)
            logs = "".join(
                f"\n--- daemon log ({rig.dir.name}) ---\n{rig.d.log()[-3000:]}"
                for rig in RIGS
                if "--- daemon log" not in text
            )
            r = Result(
                name,
                False,
                f"{type(exc).__name__}: {text.splitlines()[0] if text else ''}",
                detail=text + logs,
                causes=(exc.cause,) if isinstance(exc, Faulted) and exc.cause else (),
            )
    if not lockstep:
        _host.stop()
    for rig in RIGS:  # each scenario closes its own; none may outlive it, whatever broke
        rig.close()
    if not r.ok and not lockstep:
        in_force = cfgmod.load(
            overrides=cfgmod.assignments(
                [
                    "hal.backend=serial",
                    "hal.serial.port=sim",
                    "sim.clock=wallclock",
                    *wallclock_limits(),
                    *BRIDGE["sets"],
                ]
            )
        )
        # by the faults' codes, never their words (a torn JSON status was once taken for a timing FAULT that way)
        r.host_stalled = next(
            (why for c in r.causes if (why := timing.host_explains(c, in_force, _host.loop.result, _host.worst()))),
            "",
        )
    return r


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hopperd selftest", description=__doc__)
    ap.add_argument("scenarios", nargs="*", help=f"which (default all): {', '.join(SCENARIOS)}")
    ap.add_argument("--keep", metavar="DIR", help="keep recordings and logs in DIR")
    ap.add_argument(
        "--lockstep",
        action="store_true",
        help="in virtual time (deterministic, any machine) instead of real time against cyclictest",
    )
    ap.add_argument(
        "--myrio",
        action="store_true",
        help=f"through the myRIO bridge program (its ARM build under qemu-arm, over UDP): {', '.join(MYRIO_SCENARIOS)}",
    )
    args = ap.parse_args(argv)
    if args.myrio and args.lockstep:
        print("hopperd selftest: --myrio runs on the wall clock (the program keeps its own time)", file=sys.stderr)
        return 2
    table = MYRIO_SCENARIOS if args.myrio else SCENARIOS
    names = args.scenarios or list(table)
    unknown = [n for n in names if n not in table]
    if unknown:
        where = " through the myRIO (--myrio)" if args.myrio else ""
        print(
            f"hopperd selftest: unknown scenario {', '.join(unknown)}{where}; the scenarios: {', '.join(table)}",
            file=sys.stderr,
        )
        return 2
    base = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="hopperd-selftest-"))
    if not args.lockstep:
        wallclock_limits(lambda line: print(f"hopperd selftest: {line}", flush=True))
    results = [run(n, base / n, args.lockstep, args.myrio) for n in names]
    for r in results:
        print(r.line(), flush=True)
        if r.detail:
            print("    " + r.detail.replace("\n", "\n    "), file=sys.stderr, flush=True)
    passed = sum(r.ok for r in results)
    skipped = sum(bool(r.host_stalled) for r in results)
    failed = len(results) - passed - skipped
    print(f"{passed} passed, {failed} failed" + (f", {skipped} skipped" if skipped else ""))
    return 0 if failed == 0 else 1
