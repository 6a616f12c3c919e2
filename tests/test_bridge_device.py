"""The emulated DAQ bridge as a process: real-time scheduling of all its threads, and a clean hand-over."""

from __future__ import annotations

import os
import time

import pytest

from hopperd import config as cfgmod
from hopperd.rt_setup import device_realtime
from sim_backend.devices.daq_bridge_process import BridgeDevice

pytestmark = pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root (CI runs as root)")


def _cfg():
    return cfgmod.load(overrides={"hal": {"backend": "serial", "serial": {"port": "sim"}}})


def test_a_device_that_ends_does_not_hold_up_the_next_one():
    """Two devices at the same SCHED_FIFO priority on the same CPU (a killed daemon's device lingers
    while the restarted daemon's one runs): the one that ends must not stop the other's sampling."""
    cfg = _cfg()
    old, new = BridgeDevice(cfg), BridgeDevice(cfg)
    old.start()
    try:
        new.start()
        try:
            for dev in (old, new):
                assert "SCHED_FIFO" in device_realtime(dev.pid, cfg.loop)
            time.sleep(0.3)  # both sampling at 1 kHz
            before = new.truth()
            old.stop()  # its process tears down now
            time.sleep(0.3)
            after = new.truth()
            assert after["bridge_resyncs"] == before["bridge_resyncs"], "the new device's sampling was held up > 50 ms"
        finally:
            new.stop()
    finally:
        old.stop()
