"""The supervisor: owns the lifecycle and the control API, spawns and watches the RT loop (and recorder).

Never on the 1 kHz path. It validates operator requests, hands them to the loop through the
mailbox, watches the loop's heartbeat (loss → drive disabled through the device's own path,
FAULT, report), streams decimated telemetry and keeps the event log.
"""

from __future__ import annotations

import asyncio
import collections
import errno
import json
import multiprocessing as mp
import os
import shutil
import socket
import struct
import sys
import tempfile
import time
from typing import Any, Callable

import msgspec

from hopperd import config as cfgmod
from hopperd import timing, wire
from hopperd.lifecycle import LATCHED, POWERED, Mode, TransitionError, next_mode
from hopperd.mailbox import I, Mailbox, Verb
from hopperd.ring import TickRing
from control.row import ROW_COLUMNS

# Telemetry fields streamed to subscribers (a subset of the row; the recorder gets all of it).
TELEMETRY_FIELDS = (
    "tick", "t", "mode", "x_h", "x_f", "phi", "psi", "l", "v_f", "f_grf", "f_dt", "i_cmd", "i_meas", "i_set",
    "phase", "k_v", "tau", "f_des", "i_ff", "i_comp", "i_pid", "i_limit", "i2t", "stall_count", "f_err_int",
    "fault", "wake_us", "compute_us", "overruns", "missed", "on_ground", "at_knee_stop", "est_valid",
)
_COL = {name: i for i, name in enumerate(ROW_COLUMNS)}
_TEL_IDX = [(n, _COL[n]) for n in TELEMETRY_FIELDS if n in _COL]
_INT_FIELDS = {"tick", "mode", "phase", "stall_count", "fault", "overruns", "missed"}
_BOOL_FIELDS = {"on_ground", "at_knee_stop", "est_valid"}

FAULT_RT_LOST = 2001


class StartupError(RuntimeError):
    """The daemon cannot start for a reason the operator can fix (said in one line, no traceback)."""


class ApiError(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message


def _spawn_rt(cfg_dict: dict, backend_spec: dict, box_name: str, ring_name: str, parent_pid: int | None) -> None:
    """Entry point of the RT loop process (or thread, with parent_pid None)."""
    from hopperd.rt_loop import process_main

    process_main(cfg_dict, backend_spec, box_name, ring_name, parent_pid)



def _threads_of(pid: int) -> list[int]:
    """Thread ids of a process (Linux /proc); [] when it cannot be read."""
    try:
        return [int(t) for t in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def device_realtime(pid: int, lp) -> str:
    """Real devices keep hard time; give the simulated one SCHED_FIFO just below the loop, off its CPU.

    Every thread of it: the bridge samples in a thread of its own, and Linux scheduling and
    affinity are per thread (threads started later inherit them from the main thread, set first).
    `lp`: the `loop` config section. Returns the line to log."""
    cpus = os.sched_getaffinity(0) - ({lp.cpu} if lp.cpu >= 0 else set())
    tids = [pid] + sorted(t for t in _threads_of(pid) if t != pid)
    try:
        for tid in tids:
            try:
                if cpus:
                    os.sched_setaffinity(tid, cpus)
                if lp.rt_priority > 1:
                    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(lp.rt_priority - 10))
            except ProcessLookupError:
                continue  # a thread that ended meanwhile
    except OSError as exc:
        return f"hopperd: simulated device pid {pid}: real-time scheduling refused ({exc.strerror})"
    return f"hopperd: simulated device pid {pid} ({len(tids)} threads): SCHED_FIFO {lp.rt_priority - 10} on cpus {sorted(cpus)}"

def keep_off_cpu(cpu: int) -> str:
    """Move every thread of this process off `cpu` (the RT loop's), if another CPU is left.

    The loop preempts ordinary processes, but not the kernel while it serves their system calls
    (a kernel without full preemption), so the daemon's own non-RT work (supervisor, recorder,
    their children) stays on the other CPUs. Returns the line to log."""
    given = os.sched_getaffinity(0)
    rest = given - {cpu}
    if cpu < 0 or cpu not in given or not rest:
        return ""
    for tid in _threads_of(os.getpid()):
        try:
            os.sched_setaffinity(tid, rest)
        except OSError:
            pass
    return f"hopperd: supervisor and recorder on cpus {sorted(rest)}; cpu {cpu} is kept for the RT loop"



class Supervisor:
    def __init__(self, cfg: cfgmod.Config, *, single_process: bool = False, log: Callable[[str], None] | None = None,
                 recorder_slow_s: float = 0.0):
        self.cfg = cfg
        self.single_process = single_process
        self._cpus_given = os.sched_getaffinity(0)  # before keep_off_cpu(): the RT process's choice
        self.log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self.box = Mailbox(create=True)
        self.ring = TickRing(None, ROW_COLUMNS, capacity=cfg.loop.ring_rows, create=True)
        self.events: collections.deque = collections.deque(maxlen=500)
        self.subscribers: set[asyncio.Queue] = set()
        self.event_hooks: list[Callable[[dict], None]] = []  # the recorder attaches here
        self.device = None
        self.rt_proc: mp.Process | None = None
        self.rt_thread = None
        self.mode = Mode.IDLE  # last mode seen from the loop (or FAULT set here when the loop is lost)
        self.fault_code = 0
        self.fault_reason = ""
        self.rt_report: list[str] = []
        self._fault_seq = 0
        self._lock = asyncio.Lock()
        self._server: asyncio.base_events.Server | None = None
        self._tasks: list[asyncio.Task] = []
        self._client_tasks: set[asyncio.Task] = set()
        self._rig_lock: int | None = None
        self.recording_error = ""  # why recording does not work (shown as an alarm until it works again)
        self._recorder_t0 = 0.0  # monotonic time the current recorder was started  # fd of the flock that makes this daemon the rig's only one  # one per connection (ended at shutdown, not left dangling)
        self._stopping = False
        self.loop_stats: dict = {}  # the last second's latency and compute percentiles
        self.last_estop: dict | None = None  # the last e-stop request: counter, loop tick when it was seen
        self.recorder = None  # hopperd.recording.RecorderHandle when recording is enabled
        self.recorder_slow_s = recorder_slow_s  # test hook: an artificially slow recorder
        self.late_requests: list[str] = []  # scripted requests the loop applied after their tick (not reproducible)

    # ----------------------------------------------------------------- events
    def event(self, kind: str, message: str, **extra: Any) -> None:
        ev = {"t_wall": time.time(), "t": time.monotonic(), "kind": kind, "message": message, **extra}
        self.events.append(ev)
        self.log(f"hopperd: {kind}: {message}")
        if self.recorder is not None:
            self.recorder.event(ev)
        for hook in self.event_hooks:
            hook(ev)
        for q in list(self.subscribers):
            _offer(q, {"event": ev})

    # ----------------------------------------------------------------- processes
    def _emulated_bridge(self) -> bool:
        return self.cfg.hal.backend == "serial" and self.cfg.hal.serial.port == "sim"

    def _backend_spec(self) -> dict:
        if self.cfg.hal.backend == "sim":
            kind = "sim_virtual" if timing.profile(self.cfg) == timing.VIRTUAL else "sim_link"
            return {"kind": kind, "name": self.device.name}
        if self.cfg.hal.backend == "serial":
            return {"kind": "serial", "port": self.device.port if self._emulated_bridge() else self.cfg.hal.serial.port}
        return {"kind": self.cfg.hal.backend}

    def start_device(self) -> None:
        """The simulated test bed: in virtual time inside the RT process (hal.backend: sim, sim.clock: lockstep),
        or in its own process in real time like the hardware, behind shared memory (sim.clock: wallclock) or
        behind the DAQ-bridge firmware's host build on a pty (hal.backend: serial, port: sim)."""
        if self.cfg.hal.backend == "sim" and timing.profile(self.cfg) == timing.VIRTUAL:
            from sim_backend.devices.lockstep_device import VirtualDevice

            self.device = VirtualDevice(self.cfg)
        elif self.cfg.hal.backend == "sim":
            from sim_backend.devices.wallclock_device import SimDevice

            self.device = SimDevice(self.cfg)
        elif self._emulated_bridge():
            from sim_backend.devices.daq_bridge_process import BridgeDevice

            status = os.path.join(os.path.dirname(os.path.abspath(self.cfg.api.socket_path)), "bridge-status.json")
            self.device = BridgeDevice(self.cfg, status_path=status)
        if self.device is not None:
            self.device.start()
            if self.device.pid is not None:
                self._device_realtime(self.device.pid)

    def _device_realtime(self, pid: int) -> None:
        self.log(device_realtime(pid, self.cfg.loop))

    def start_rt(self) -> None:
        self.box.q[I.EXIT_REQ] = 0
        self.box.q[I.TICK] = 0
        spec = self._backend_spec()
        cfg_dict = cfgmod.to_dict(self.cfg)
        if self.single_process:
            import threading

            self.rt_thread = threading.Thread(
                target=_spawn_rt, args=(cfg_dict, spec, self.box.name, self.ring.name, None), daemon=True
            )
            self.rt_thread.start()
        else:
            ctx = mp.get_context("spawn")
            self.rt_proc = ctx.Process(target=_spawn_rt, args=(cfg_dict, spec, self.box.name, self.ring.name, os.getpid()),
                                       name="hopperd-rt", daemon=True)
            mine = os.sched_getaffinity(0)
            os.sched_setaffinity(0, self._cpus_given)  # the RT process picks its CPU from what the daemon was given
            try:
                self.rt_proc.start()
            finally:
                os.sched_setaffinity(0, mine)

    def start_recorder(self) -> None:
        from hopperd.mailbox import F
        from hopperd.recording import RecorderHandle

        self._recorder_t0 = time.monotonic()
        self.recorder = RecorderHandle(self.cfg, self.ring.name, self.box.d[F.START_T], slow_s=self.recorder_slow_s)
        self.recorder.params(time.monotonic(), self.cfg.controller)

    async def _watch_recorder(self) -> None:
        """Recorder news as events; a recording failure is an alarm (events, status, the console's banner);
        a dead recorder is replaced at once, so the next run is recorded (or refused, saying why)."""
        while True:
            await asyncio.sleep(0.2)
            rec = self.recorder
            if rec is None:
                continue
            for kind, payload in rec.poll():
                if kind in ("opened", "closed"):
                    self.event("recording", f"{kind} {payload['path']}", path=payload["path"])
                elif kind == "error":
                    self.recording_error = payload["cause"]
                    self.event("recording_error", f"recording stopped: {payload['cause']} ({payload['rows_durable']} "
                                                  f"of {payload['rows_written']} rows written are on disk)",
                               cause=payload["cause"])
            if not rec.alive():
                if not rec.dead_reported:
                    rec.dead_reported = True
                    why = f"; its last error: {rec.status()['error']}" if rec.status().get("error") else ""
                    self.recording_error = self.recording_error or f"recorder process died (exit code {rec.proc.exitcode})"
                    self.event("recording_error", f"recorder process died (exit code {rec.proc.exitcode}){why}; the "
                                                  "loop is unaffected; a new recorder starts (at most one per 5 s)")
                if not self._stopping and time.monotonic() - self._recorder_t0 >= 5.0:
                    self.start_recorder()

    def recording_problem(self) -> str:
        """Why recording cannot work now ("" when it can): the directory, the free space, the recorder."""
        rc = self.cfg.recording
        directory = os.path.abspath(rc.directory)
        try:
            os.makedirs(directory, exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=directory, prefix=".hopperd-probe-"):
                pass
        except OSError as exc:
            name = errno.errorcode.get(exc.errno or 0, "EIO")
            return f"recording directory {directory} is not writable: {name} ({exc.strerror or exc})"
        free = shutil.disk_usage(directory).free / 1e6
        if free < rc.min_free_mb:
            return (f"recording disk nearly full: {free:.1f} MB free on {directory}, below recording.min_free_mb = "
                    f"{rc.min_free_mb:g} MB")
        if self.recorder is None or not self.recorder.alive():
            return "the recorder process is not running"
        return ""

    def _check_recording(self, what: str) -> None:
        """Before a run: refuse it while recording is enabled and required but cannot work; else warn."""
        if not self.cfg.recording.enabled or self.recorder is None:
            return
        problem = self.recording_problem()
        if not problem:
            if self.recording_error:  # it works again: let the recorder open files again
                self.recording_error = ""
                self.recorder.retry()
            return
        self.recording_error = problem
        if self.cfg.recording.required:
            raise ApiError("recording", f"cannot {what}: {problem}; fix it, or set recording.required: false to run "
                                        "unrecorded")
        self.event("warning", f"{what} without a recording: {problem}")

    def rt_alive(self) -> bool:
        if self.rt_proc is not None:
            return self.rt_proc.is_alive()
        return self.rt_thread is not None and self.rt_thread.is_alive()

    async def wait_rt_up(self, timeout: float = 30.0, ticking: bool = True) -> None:
        """Until the loop ticks (or, `ticking=False`, until it is ready to: virtual time held at tick 0)."""
        t_end = time.monotonic() + timeout
        while (self.box.q[I.TICK] < 10) if ticking else not self.box.q[I.LOOP_READY]:
            if not self.rt_alive():
                raise RuntimeError(f"RT loop process exited during start-up (exit code {self.rt_proc.exitcode})")
            if time.monotonic() > t_end:
                raise RuntimeError("RT loop did not start ticking")
            await asyncio.sleep(0.01)
        self._sync_mode()  # a fault in the first ticks is an event with its reason like any other

    def _rt_lost(self, why: str) -> None:
        """Layer 3: the loop is gone or frozen → FAULT and report. No backend here has a second path to the
        drive, so cutting the current is the device watchdog's job (layer 4), which needs no help from us."""
        self.mode = Mode.FAULT
        self.fault_code = FAULT_RT_LOST
        self.fault_reason = why
        self.event("fault", why, code=FAULT_RT_LOST)

    async def _watch(self) -> None:
        """Heartbeat and mode watch, every 2 ms."""
        last_tick, last_change = -1, time.monotonic()
        timeout = timing.heartbeat_timeout(self.cfg)
        while True:
            await asyncio.sleep(0.002)
            if self.fault_code == FAULT_RT_LOST:
                self._report_rt_exit()
                continue
            now = time.monotonic()
            tick = self.box.q[I.TICK]
            if tick != last_tick:
                last_tick, last_change = tick, now
            alive = self.rt_alive()
            if not alive or now - last_change > timeout:
                if alive and self.rt_proc is not None:
                    why = f"RT loop heartbeat lost (no tick for {1e3 * (now - last_change):.0f} ms)"
                else:
                    code = self.rt_proc.exitcode if self.rt_proc is not None else None
                    why = f"RT loop process died (exit code {code})" if code is None or code >= 0 else \
                        f"RT loop process killed by signal {-code}"
                self._rt_lost(why)
                continue
            self._sync_mode()

    def _report_rt_exit(self) -> None:
        """After a lost heartbeat: once the process is really gone, say how it ended (once)."""
        p = self.rt_proc
        if p is None or p.is_alive() or getattr(self, "_rt_exit_reported", None) is p:
            return
        self._rt_exit_reported = p
        how = f"killed by signal {-p.exitcode}" if p.exitcode is not None and p.exitcode < 0 else f"exit code {p.exitcode}"
        if "process" not in self.fault_reason:
            self.fault_reason += f"; RT loop process {how}"
            self.event("rt_exit", f"RT loop process {how}")

    def _sync_mode(self) -> None:
        mode = Mode(self.box.q[I.MODE])
        fseq = self.box.q[I.FAULT_SEQ]
        if fseq != self._fault_seq:
            self._fault_seq = fseq
            self.fault_reason = self.box.fault_reason()
            self.fault_code = self.box.q[I.FAULT]
        if mode != self.mode:
            old, self.mode = self.mode, mode
            if mode == Mode.FAULT:
                self.event("fault", self.fault_reason or "fault", code=self.fault_code, previous=old.name)
            else:
                self.event("transition", f"{old.name} -> {mode.name}", previous=old.name, mode=mode.name)

    def _report_late_ticks(self, seen: int) -> int:
        """A warning event when the loop overran since the last look (its figures: how many, the worst, when);
        returns the overrun count seen now. On the rig's clock the loop itself faults over its budget."""
        q = self.box.q
        n = int(q[I.OVERRUNS])
        if n > seen:
            virtual = timing.profile(self.cfg) == timing.VIRTUAL
            worst_ms, at = q[I.LATE_WORST_US] * 1e-3, q[I.LATE_WORST_TICK] / self.cfg.loop.rate_hz
            self.event("warning", f"{n - seen} late tick(s) (overruns) in the last second, {n} in all, {int(q[I.MISSED])} "
                                  f"deadlines skipped; worst {worst_ms:.1f} ms late at t = {at:.3f} s"
                       + ("; virtual time: the run was delayed, its physics was not" if virtual else
                          f"; FAULT at {self.cfg.loop.overrun_budget} within {self.cfg.loop.overrun_window:g} s"),
                       overruns=n, missed=int(q[I.MISSED]), worst_late_ms=worst_ms, worst_t=at)
        return n

    async def _loop_stats(self) -> None:
        """Exact per-second latency/compute percentiles over every tick (the ring has them all); late-tick warnings."""
        import numpy as np

        reader = TickRing(self.ring.name, ROW_COLUMNS)
        iw, ic = _COL["wake_us"], _COL["compute_us"]
        overruns = 0
        try:
            while True:
                await asyncio.sleep(1.0)
                overruns = self._report_late_ticks(overruns)
                rows, _, _ = reader.read_new()
                if len(rows):
                    w, c = rows[:, iw], rows[:, ic]
                    self.loop_stats = {
                        "ticks": int(len(rows)), "wake_p50_us": float(np.percentile(w, 50)),
                        "wake_p99_us": float(np.percentile(w, 99)), "wake_max_us": float(w.max()),
                        "compute_p50_us": float(np.percentile(c, 50)), "compute_p99_us": float(np.percentile(c, 99)),
                        "compute_max_us": float(c.max())}
        finally:
            reader.close()

    async def _telemetry(self) -> None:
        period = 1.0 / self.cfg.api.telemetry_hz
        while True:
            await asyncio.sleep(period)
            if not self.subscribers:
                continue
            row = self.ring.latest()
            if row is None:
                continue
            msg = {"telemetry": telemetry_of(row), "mode": self.mode.name, "fault_reason": self.fault_reason,
                   "stale": self.fault_code == FAULT_RT_LOST, "alarm": self.recording_error}
            for q in list(self.subscribers):
                _offer(q, msg)

    # ----------------------------------------------------------------- requests
    async def _loop_request(self, verb: Verb, payload: bytes = b"", timeout: float = 1.0, at_tick: int = 0) -> str:
        """Hand a request to the loop and wait for its answer; `at_tick`: the loop holds it until that tick."""
        if self.fault_code == FAULT_RT_LOST and verb != Verb.RESET:
            raise ApiError("rt_lost", f"the RT loop is gone ({self.fault_reason}); reset restarts it")
        async with self._lock:
            wait = max(0, at_tick - int(self.box.q[I.TICK])) / self.cfg.loop.rate_hz
            seq = self.box.post(verb, payload, at_tick)
            t_end = time.monotonic() + timeout + 2.0 * wait
            while not self.box.answered(seq):
                if time.monotonic() > t_end:
                    raise ApiError("timeout", f"the RT loop did not answer {verb.name.lower()} within {timeout} s")
                await asyncio.sleep(0.0005)
            code, message = self.box.result()
        if code:
            raise ApiError("invalid_state" if code == 1 else "internal", message)
        self._sync_mode()
        return message

    def estop(self, source: str) -> None:
        """Request the e-stop; the loop applies it in the next tick. Always accepted."""
        self.box.request_estop()
        self.last_estop = {"request": int(self.box.q[I.ESTOP_REQ]), "request_tick": int(self.box.q[I.TICK]),
                           "t": time.monotonic()}
        self.event("operator", f"estop ({source})")

    async def reset(self) -> str:
        if self.fault_code == FAULT_RT_LOST:
            self.fault_code, self.fault_reason = 0, ""
            if self.rt_proc is not None:
                self.rt_proc.join(timeout=1.0)
            self.box.q[I.MODE] = int(Mode.IDLE)
            self.box.q[I.FAULT] = 0
            self.start_rt()
            await self.wait_rt_up()
            if self.recorder is not None:
                from hopperd.mailbox import F

                self.recorder.send("t0", {"t0": self.box.d[F.START_T]})
            self.mode = Mode.IDLE
            self.event("transition", "FAULT -> IDLE (RT loop restarted)", mode="IDLE")
            await self._restore_plant()
            return "IDLE"
        await self._restore_plant()
        return await self._loop_request(Verb.RESET)

    async def _restore_plant(self) -> None:
        """A reset of the simulated test bed also brings back a plant whose state went non-finite or out of
        its physical bounds (at rest, as configured); the event says why."""
        if self.device is None or not hasattr(self.device, "reset_plant"):
            return
        try:
            why = await asyncio.to_thread(self.device.reset_plant)
        except RuntimeError as exc:
            self.event("warning", f"reset: the simulated plant did not answer ({exc})")
            return
        if why:
            self.event("reset", f"simulated plant restored at rest: {why}")

    async def set_params(self, params: dict) -> dict:
        if not isinstance(params, dict) or not params:
            raise ApiError("bad_request", 'set needs "params": {"controller.KEY": value, ...}')
        for key in params:
            if not isinstance(key, str) or not key.startswith("controller."):
                raise ApiError("bad_param", f"{key}: only controller.* parameters can be set while the daemon runs")
        try:
            new = cfgmod.replace(self.cfg, params)
        except cfgmod.ConfigError as exc:
            raise ApiError("invalid_param", "; ".join(exc.problems)) from None
        await self._loop_request(Verb.SET_PARAMS, msgspec.json.encode(new.controller))
        old = self.cfg
        self.cfg = new
        if self.recorder is not None:
            self.recorder.params(time.monotonic(), new.controller)
        changed = {k: {"old": _dotted(old, k), "new": _dotted(new, k)} for k in params}
        self.event("params", ", ".join(f"{k}: {v['old']} -> {v['new']}" for k, v in changed.items()), changed=changed)
        return changed

    def status(self) -> dict:
        row = self.ring.latest()
        from hopperd.rt_setup import granted_dict

        return {
            "mode": self.mode.name,
            "fault_code": self.fault_code,
            "fault_reason": self.fault_reason,
            "tick": int(self.box.q[I.TICK]),
            "overruns": int(self.box.q[I.OVERRUNS]),
            "missed": int(self.box.q[I.MISSED]),
            "realtime": granted_dict(self.box.q[I.GRANTED]),
            "rt_pid": int(self.box.q[I.PID]),
            "loop_stats": self.loop_stats,
            "estop": self._estop_status(),
            "device": self.device.truth() if self.device is not None else None,
            "device_pid": self.device.pid if self.device is not None else None,
            "link": json.loads(self.box.stats()) if self.box.q[I.STATS_LEN] else None,
            "rt_alive": self.rt_alive(),
            "backend": self.cfg.hal.backend,
            "timing": timing.profile(self.cfg),
            "recording": self.recorder.status() if self.recorder is not None else {"active": False, "alive": False},
            "alarm": self.recording_error,
            "telemetry": telemetry_of(row) if row is not None else None,
        }

    def _estop_status(self) -> dict | None:
        if self.last_estop is None:
            return None
        applied = self.box.q[I.ESTOP_SEEN] >= self.last_estop["request"]
        return dict(self.last_estop, applied=bool(applied),
                    applied_tick=int(self.box.q[I.ESTOP_TICK]) if applied else None)

    async def inject(self, req: dict) -> dict:
        """Fault injection into the simulated test bed (refused on real hardware)."""
        if self.device is None:
            raise ApiError("unavailable", "fault injection needs the simulated test bed (hal.backend: sim, or serial "
                                          "with port: sim)")
        from sim_backend.faults import FAULTS, check_fault

        name, value = req.get("name"), req.get("value")
        if not isinstance(name, str):
            raise ApiError("bad_request", 'inject needs "name" (a string) and "value"')
        try:
            if name in FAULTS:  # refused here, before it reaches the plant (wire faults: the bridge checks them)
                value = check_fault(name, value)
            await asyncio.to_thread(self.device.inject, name, value)
        except (KeyError, ValueError, TypeError, RuntimeError) as exc:
            raise ApiError("bad_request", f"inject {name}: {exc}") from None
        self.event("inject", f"{name} = {value!r}")
        return {"injected": name}

    async def dispatch(self, req: Any, at_tick: int = 0) -> dict:
        """One API request (already parsed JSON) → the response object. `at_tick` (scripted runs, not the
        socket): start, stop and home take effect at that loop tick, so a script repeats exactly."""
        if not isinstance(req, dict):
            raise ApiError("bad_request", "a request is a JSON object like {\"cmd\": \"status\"}")
        cmd = req.get("cmd")
        if not isinstance(cmd, str):
            raise ApiError("bad_request", 'missing "cmd" (a string): status, start, stop, estop, reset, home, set, '
                                          "record, config, events, subscribe")
        if cmd == "estop":
            self.estop("api")
            return {"mode": "ESTOP"}
        if cmd == "status":
            return self.status()
        if cmd in ("start", "stop", "home"):
            if self.fault_code == FAULT_RT_LOST:
                raise ApiError("invalid_state", f"cannot {cmd} in FAULT: {self.fault_reason}; reset first")
            try:
                next_mode(cmd, self.mode)  # refuse early with the same message the loop would give
            except TransitionError as exc:
                raise ApiError("invalid_state", str(exc)) from None
            if cmd in ("start", "home"):
                self._check_recording(cmd)
            self.event("operator", cmd)
            verb = {"start": Verb.START, "stop": Verb.STOP, "home": Verb.HOME}[cmd]
            mode = await self._loop_request(verb, at_tick=at_tick)
            applied = int(self.box.q[I.CMD_APPLIED_TICK])
            if at_tick and applied > at_tick:
                self.late_requests.append(f"{cmd} for tick {at_tick} applied at tick {applied}")
            return {"mode": mode}
        if cmd == "reset":
            if self.mode not in LATCHED:
                raise ApiError("invalid_state", f"cannot reset in {self.mode.name}: nothing to reset")
            self.event("operator", "reset")
            return {"mode": await self.reset()}
        if cmd == "set":
            return {"changed": await self.set_params(req.get("params"))}
        if cmd == "config":
            return {"config": cfgmod.to_dict(self.cfg)}
        if cmd == "events":
            return {"events": list(self.events)}
        if cmd == "record":
            return await self.record(req)
        if cmd == "inject":
            return await self.inject(req)
        raise ApiError("unknown_command", f"unknown cmd {cmd!r}")

    async def record(self, req: dict) -> dict:
        action = req.get("action")
        if action == "start" and (self.recorder is None or not self.recorder.alive()):
            self.start_recorder()
            await self.recorder.wait_up()
        if action == "start":
            problem = self.recording_problem()
            if problem:
                self.recording_error = problem
                raise ApiError("recording", f"cannot record: {problem}")
            self.recording_error = ""
        if self.recorder is None:
            raise ApiError("unavailable", "recording is off in this daemon (recording.enabled: false)")
        if action not in ("start", "stop"):
            raise ApiError("bad_request", 'record needs "action": "start" or "stop"')
        note = req.get("note", "")
        if not isinstance(note, str):
            raise ApiError("bad_request", '"note" must be a string')
        result = self.recorder.start(note) if action == "start" else self.recorder.stop()
        self.event("operator", f"record {action}" + (f" ({note})" if note else ""))
        return result

    async def home_and_start(self, timeout: float = 10.0, home_tick: int = 0, settle_ticks: int = 0) -> int:
        """Home (at loop tick `home_tick`, 0: now), wait for READY, start `settle_ticks` after READY was entered
        (0: now); returns the tick at which RUNNING began. For scripted runs (`hopperd sim`, the benchmarks):
        with fixed ticks on the virtual-time test bed the run repeats exactly."""
        await self.dispatch({"cmd": "home"}, at_tick=home_tick)
        t_end = time.monotonic() + timeout
        while self.mode != Mode.READY:
            if self.mode in LATCHED or time.monotonic() > t_end:
                raise RuntimeError(f"homing did not finish: {self.mode.name} {self.fault_reason}")
            await asyncio.sleep(0.002)
        at = int(self.box.q[I.MODE_TICK]) + settle_ticks if settle_ticks else 0
        await self.dispatch({"cmd": "start"}, at_tick=at)
        return int(self.box.q[I.CMD_APPLIED_TICK])

    # ----------------------------------------------------------------- socket server
    async def serve(self) -> None:
        path = self.cfg.api.socket_path
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if os.path.exists(path):
            os.unlink(path)
        self._server = await asyncio.start_unix_server(self._client, path=path, limit=self.cfg.api.max_line)
        gid = -1
        if self.cfg.api.socket_group:
            import grp

            gid = grp.getgrnam(self.cfg.api.socket_group).gr_gid
            os.chown(path, -1, gid)
        os.chmod(path, 0o660)
        self._sock_gid = gid if gid >= 0 else os.getgid()

    def _peer_allowed(self, writer: asyncio.StreamWriter) -> tuple[bool, str]:
        sock = writer.get_extra_info("socket")
        creds = sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
        pid, uid, gid = struct.unpack("3i", creds)
        api = self.cfg.api
        if uid == 0 or uid == os.getuid() or uid in api.allowed_uids:
            return True, ""
        if gid == self._sock_gid or gid in api.allowed_gids:
            return True, ""
        return False, f"peer uid {uid} gid {gid} (pid {pid}) is not allowed"

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        ok, why = self._peer_allowed(writer)
        if ok and len(self._client_tasks) >= self.cfg.api.max_clients:
            ok, why = False, f"{len(self._client_tasks)} clients connected already (api.max_clients)"
            code = "busy"
        else:
            code = "forbidden"
        task = asyncio.current_task()
        self._client_tasks.add(task)
        try:
            if not ok:
                writer.write(_err(code, why))
                await writer.drain()
                return
            while True:
                try:
                    line = await reader.readuntil(b"\n")
                except asyncio.LimitOverrunError as exc:
                    # Too long: drop it through its newline without buffering it, answer once.
                    await _discard_line(reader, exc.consumed)
                    writer.write(_err("line_too_long", f"request longer than {self.cfg.api.max_line} bytes"))
                    await writer.drain()
                    continue
                except asyncio.IncompleteReadError as exc:
                    if exc.partial.strip():
                        writer.write(_err("incomplete", "connection closed before the end of the request line"))
                        await writer.drain()
                    return
                await self._handle_line(line, writer)
        except (ConnectionError, BrokenPipeError):
            return
        finally:
            self._client_tasks.discard(task)
            writer.close()

    async def _handle_line(self, line: bytes, writer: asyncio.StreamWriter) -> None:
        if not line.strip():
            return
        try:
            req = wire.parse_request(line)
        except wire.WireError as exc:
            writer.write(_err(exc.code, exc.message))
            await writer.drain()
            return
        rid = req.get("id") if isinstance(req, dict) else None
        if isinstance(req, dict) and req.get("cmd") == "subscribe":
            await self._subscribe(writer, rid)
            return
        try:
            result = await self.dispatch(req)
            resp = {"ok": True, **result}
        except ApiError as exc:
            resp = {"ok": False, "error": {"code": exc.code, "message": exc.message}}
        except Exception as exc:  # noqa: BLE001 - a bug must answer, not kill the server
            resp = {"ok": False, "error": {"code": "internal", "message": f"{type(exc).__name__}: {exc}"}}
        if rid is not None:
            resp["id"] = rid
        writer.write(wire.dumps(resp))
        await writer.drain()

    async def _subscribe(self, writer: asyncio.StreamWriter, rid) -> None:
        """Stream telemetry and events on this connection until the peer goes away."""
        q: asyncio.Queue = asyncio.Queue(maxsize=256)
        self.subscribers.add(q)
        try:
            writer.write(wire.dumps({"ok": True, "subscribed": True, "id": rid}))
            while True:
                msg = await q.get()
                writer.write(wire.dumps(msg))
                await writer.drain()
        finally:
            self.subscribers.discard(q)

    # ----------------------------------------------------------------- whole life
    def take_rig(self) -> None:
        """Exactly one daemon owns a rig: an exclusive flock on `<socket>.lock`, taken before any hardware is
        opened and held for the daemon's life. A second daemon on the same socket ends here, naming the
        first; a lock whose owner died is free again (the kernel drops it), so a stale socket is replaced."""
        import fcntl

        path = self.cfg.api.socket_path + ".lock"
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o660)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise StartupError(f"another hopperd (pid {owner}) is running on {self.cfg.api.socket_path} (lock "
                               f"{path}); stop it first, or give this one another --socket") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._rig_lock = fd

    async def start(self) -> None:
        self.take_rig()
        if not self.single_process:  # a single-process loop is a thread of ours: it needs our mask
            line = keep_off_cpu(self.cfg.loop.cpu)
            if line:
                self.log(line)
        # Virtual time starts when everything is up (the recorder attached, the socket served), so that
        # tick 0, and a script at fixed ticks, are the same in every run however slow the start-up was.
        hold = timing.profile(self.cfg) == timing.VIRTUAL
        self.box.q[I.HOLD] = int(hold)
        self.start_device()
        self.start_rt()
        await self.wait_rt_up(ticking=not hold)
        if self.cfg.recording.enabled:
            self.start_recorder()
            await self.recorder.wait_up()
            problem = self.recording_problem()
            if problem:
                self.recording_error = problem
                self.event("recording_error", f"recording cannot work: {problem}"
                           + ("; home and start are refused until it can" if self.cfg.recording.required else ""))
        await self.serve()
        if hold:
            from hopperd.mailbox import F

            self.box.q[I.HOLD] = 0
            await self.wait_rt_up()
            if self.recorder is not None:
                self.recorder.send("t0", {"t0": self.box.d[F.START_T]})
        self._tasks = [asyncio.create_task(self._watch()), asyncio.create_task(self._telemetry()),
                       asyncio.create_task(self._watch_recorder()), asyncio.create_task(self._loop_stats())]
        self.event("daemon", f"up: backend {self.cfg.hal.backend}, socket {self.cfg.api.socket_path}; "
                             f"{timing.banner(self.cfg)}")

    async def shutdown(self) -> None:
        """Motor off, loop ended, processes reaped, shared memory released."""
        if self._stopping:
            return
        self._stopping = True
        if self.fault_code != FAULT_RT_LOST:
            self._sync_mode()  # decide on the loop's mode, not on our last copy of it
        if self.mode in POWERED:  # motor off first, said as what it is
            self.event("shutdown", f"e-stop: the daemon is ending while {self.mode.name}")
            self.box.request_estop()
            t_end = time.monotonic() + 0.1
            while self.box.q[I.ESTOP_SEEN] != self.box.q[I.ESTOP_REQ] and self.rt_alive() and time.monotonic() < t_end:
                await asyncio.sleep(0.001)
        self.box.q[I.EXIT_REQ] = 1  # the loop's way out commands 0 A with the drive disabled (RtLoop.safe_off)
        if self._server is not None:
            self._server.close()
            try:
                os.unlink(self.cfg.api.socket_path)
            except FileNotFoundError:
                pass
        for t in self._tasks + list(self._client_tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, *self._client_tasks, return_exceptions=True)
        if self.rt_proc is not None:
            self.rt_proc.join(timeout=2.0)
            if self.rt_proc.is_alive():
                self.rt_proc.kill()
                self.rt_proc.join(timeout=1.0)
        if self.rt_thread is not None:
            self.rt_thread.join(timeout=2.0)
        if self.recorder is not None:
            self.recorder.close()
        if self.device is not None:
            self.device.stop()
        self.ring.close()
        self.box.close()
        if self._rig_lock is not None:
            os.close(self._rig_lock)  # after the socket is gone: the next daemon may take the rig
            self._rig_lock = None
        for tid in _threads_of(os.getpid()):  # give back the CPUs keep_off_cpu() took (a host process lives on)
            try:
                os.sched_setaffinity(tid, self._cpus_given)
            except OSError:
                pass


def telemetry_of(row) -> dict:
    out = {}
    for name, i in _TEL_IDX:
        v = float(row[i])
        out[name] = int(v) if name in _INT_FIELDS else bool(v) if name in _BOOL_FIELDS else v
    return out


def _dotted(cfg, key: str):
    obj = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return msgspec.to_builtins(obj)


def _offer(q: asyncio.Queue, msg: dict) -> None:
    """A slow subscriber loses its oldest messages, never slows anyone else."""
    if q.full():
        try:
            q.get_nowait()
        except asyncio.QueueEmpty:
            pass
    q.put_nowait(msg)


async def _discard_line(reader: asyncio.StreamReader, consumed: int) -> None:
    await reader.readexactly(consumed)
    while True:
        try:
            await reader.readuntil(b"\n")
            return
        except asyncio.LimitOverrunError as exc:
            await reader.readexactly(exc.consumed)


def _err(code: str, message: str) -> bytes:
    return wire.dumps({"ok": False, "error": {"code": code, "message": message}})
