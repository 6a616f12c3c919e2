"""`hopperd run` and `hopperd sim`: the supervisor in the foreground, with clean shutdown on signals."""

from __future__ import annotations

import asyncio
import os
import signal
import sys
import tempfile
import time

from hopperd import config as cfgmod
from hopperd.lifecycle import Mode
from hopperd.supervisor import Supervisor


def default_sim_socket() -> str:
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    return os.path.join(base, f"hopperd-sim-{os.getuid()}.sock")


async def _until_signal(stop: asyncio.Event) -> None:
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)


async def run_daemon(cfg: cfgmod.Config, single_process: bool = False, recorder_slow_s: float = 0.0) -> int:
    """The service: supervisor up → READY=1 and the heartbeat-gated watchdog → until SIGTERM/SIGINT → STOPPING=1."""
    from hopperd import systemd

    notifier = systemd.Notifier.from_env()  # also hides the notify variables from the child processes
    log = systemd.make_logger()
    sup = Supervisor(cfg, single_process=single_process, recorder_slow_s=recorder_slow_s, log=log)
    stop = asyncio.Event()
    await _until_signal(stop)
    watchdog = None
    try:
        notifier.status("starting: device, RT loop, recorder")
        try:
            await sup.start()
        except Exception as exc:
            log(f"hopperd: error: start-up failed: {type(exc).__name__}: {exc}")
            notifier.status(f"start-up failed: {exc}")
            raise
        hook = systemd.status_hook(notifier)
        sup.event_hooks.append(hook)
        notifier.ready(f"{sup.mode.name}: backend {cfg.hal.backend}, socket {cfg.api.socket_path}")
        if notifier.watchdog_s:
            watchdog = asyncio.create_task(systemd.watchdog_task(sup, notifier, log=log))
            log(f"hopperd: systemd: watchdog every {notifier.watchdog_s / 2:g} s while the RT heartbeat advances")
        await stop.wait()
        sup.event_hooks.remove(hook)  # the shutdown's own e-stop is not news for `systemctl status`
        notifier.stopping("stopping: motor off, RT loop ending")
    finally:
        if watchdog is not None:
            watchdog.cancel()
        await sup.shutdown()
        notifier.close()
    return 0


async def _wait_mode(sup: Supervisor, modes: set[Mode], timeout: float) -> bool:
    t_end = time.monotonic() + timeout
    while sup.mode not in modes:
        if sup.mode in (Mode.FAULT, Mode.ESTOP) and sup.mode not in modes:
            return False
        if time.monotonic() > t_end:
            return False
        await asyncio.sleep(0.01)
    return True


def _status_line(sup: Supervisor) -> str:
    s = sup.status()
    t = s["telemetry"] or {}
    return (f"{s['mode']:<8} t={t.get('t', 0):7.2f}s x_h={t.get('x_h', 0):.3f} x_f={t.get('x_f', 0):.3f} "
            f"phase={'PUSH' if t.get('phase') else 'FALL'} i_cmd={t.get('i_cmd', 0):+5.2f}A "
            f"overruns={s['overruns']} wake={t.get('wake_us', 0):.0f}us")


async def run_sim(cfg: cfgmod.Config, duration: float, single_process: bool = False) -> int:
    """Home, hop for `duration` seconds with a status line a second, stop, exit."""
    sup = Supervisor(cfg, single_process=single_process)
    stop = asyncio.Event()
    await _until_signal(stop)
    rc = 0
    try:
        await sup.start()
        print(f"hopperd sim: socket {cfg.api.socket_path}", flush=True)
        try:
            await sup.home_and_start()
        except RuntimeError as exc:
            print(f"hopperd sim: {exc}", file=sys.stderr)
            return 1
        t_end = time.monotonic() + duration
        while time.monotonic() < t_end and not stop.is_set():
            try:
                await asyncio.wait_for(stop.wait(), timeout=min(1.0, max(0.0, t_end - time.monotonic())))
            except asyncio.TimeoutError:
                pass
            print(_status_line(sup), flush=True)
            if sup.mode in (Mode.FAULT, Mode.ESTOP):
                print(f"hopperd sim: {sup.mode.name}: {sup.fault_reason}", file=sys.stderr)
                rc = 1
                break
        if sup.mode == Mode.RUNNING:
            await sup.dispatch({"cmd": "stop"})
            await _wait_mode(sup, {Mode.READY}, 10.0)
        print(_status_line(sup), flush=True)
    finally:
        await sup.shutdown()
    return rc
