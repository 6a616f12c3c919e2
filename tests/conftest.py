"""Test tiers and shared fixtures: every test is `unit`, `process`, `realtime` or `hil` (pytest -m NAME).

- unit: pure computation and in-process objects (the fast tier, `pytest -m unit`).
- process: real daemon or device processes, in virtual time, asserting exact outcomes.
- realtime: wall-clock devices and links, judged against the host's own jitter measured in the
  same run (hopperd.hostjitter); each timing assertion's message gives both figures.
- hil: the hardware-in-the-loop scenarios of `hopperd selftest` (real time as well).

A module's tier is in the table below (one place); a test may add `@pytest.mark.realtime` itself.
"""

from __future__ import annotations

import pytest

TIERS = ("unit", "process", "realtime", "hil")

_MODULE_TIER = {
    "test_daemon": "process",
    "test_recording": "process",
    "test_systemd_daemon": "process",
    "test_tui_console": "process",
    "test_tui_reconnect": "process",
    "test_replay_analysis": "process",
    "test_serial_daemon": "realtime",
    "test_bridge_device": "realtime",
    "test_canopen_kill": "realtime",
    "test_hil": "hil",
}


def pytest_configure(config):
    for tier in TIERS:
        config.addinivalue_line("markers", f"{tier}: test tier (see tests/conftest.py)")


def pytest_collection_modifyitems(config, items):
    for item in items:
        have = {m.name for m in item.iter_markers()} & set(TIERS)
        tier = _MODULE_TIER.get(item.module.__name__.rsplit(".", 1)[-1], "unit")
        if tier not in have and not (tier == "unit" and have):
            item.add_marker(getattr(pytest.mark, tier))
