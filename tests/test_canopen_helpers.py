"""Helpers shared by the CANopen tests (no tests here): a private loopback channel, the simulated drive, a paced tick loop."""

from __future__ import annotations

import socket
import time

from hal.can_loopback import LoopbackBus
from hal.canopen_backend import CanopenBackend
from sim_backend.cia402_drive import Cia402Drive

GROUP = "239.255.67.1"
DEADLINE = 5.0  # [s] bound on every wait; a pass takes milliseconds


def free_channel() -> str:
    """A GROUP:PORT no other test run is using (the kernel's free UDP port), so parallel runs stay apart."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"{GROUP}:{s.getsockname()[1]}"


def make_drive(cfg, channel: str, **over) -> Cia402Drive:
    args = dict(node_id=cfg.hal.canopen.node_id, rated_torque=cfg.hal.canopen.rated_torque,
                theta_m=cfg.drivetrain.theta_m, d_m=cfg.drivetrain.d_m, tau_i=cfg.sim.escon.tau_i,
                increments_per_rev=cfg.hal.canopen.increments_per_rev)
    args.update(over)
    return Cia402Drive(LoopbackBus(channel), **args)


def make_backend(cfg, channel: str) -> CanopenBackend:
    return CanopenBackend.from_config(cfg, bus=LoopbackBus(channel))


def wait_for(pred, timeout: float = DEADLINE) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.0005)
    return pred()


def tick_until(backend, cmd, pred, timeout: float = DEADLINE):
    """Run write/read ticks (paced at about 1 kHz) until pred(sample) holds; return the sample or fail."""
    end = time.monotonic() + timeout
    while True:
        backend.write(cmd)
        time.sleep(0.0005)
        s = backend.read()
        if pred(s):
            return s
        if time.monotonic() > end:
            raise AssertionError(f"condition not reached within {timeout} s; last sample {s.as_dict()}")
