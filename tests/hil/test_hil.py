"""Hardware-in-the-loop scenarios (also `hopperd selftest [--lockstep]`): daemon → serial → emulated bridge → plant,
judged on MCAP.

Each scenario twice: in virtual time (the board one period per COMMAND frame: must PASS on any machine, under
load too) and on the wall clock (the lab PC's form: a timing FAULT the host's own stall explains is a SKIP); the myRIO's
scenarios on the wall clock through its program under qemu."""

from __future__ import annotations

import pytest

from hopperd.tools import selftest

pytestmark = pytest.mark.hil


@pytest.mark.process  # virtual time: nothing to time against the host, so not in the wall-clock group
@pytest.mark.parametrize("name", list(selftest.SCENARIOS))
def test_scenario_in_virtual_time(name, tmp_path):
    """The lock-step form: deterministic, judged exactly on any machine; it must PASS, never SKIP."""
    r = selftest.run(name, tmp_path, lockstep=True)
    print(r.line())
    if r.detail:
        print(r.detail)
    assert r.ok and not r.host_stalled, r.line()


@pytest.mark.parametrize("name", list(selftest.SCENARIOS))
def test_scenario(name, tmp_path):
    r = selftest.run(name, tmp_path)
    print(r.line())  # one summary line per scenario (pytest -s / -rA shows it)
    if r.detail:
        print(r.detail)  # shown with the failure: the error and the daemon's log tail
    if r.host_stalled:
        pytest.skip(r.line())  # a timing FAULT the host's own stall over the same run explains (both figures)
    assert r.ok, r.line()


@pytest.mark.parametrize("name", list(selftest.MYRIO_SCENARIOS))
def test_scenario_through_the_myrio(name, tmp_path):
    """The same scenarios through the myRIO program's ARM build under qemu-arm over UDP (`hopperd selftest --myrio`):
    wall clock only, as the program keeps its own time. Before (3.4)/(3.8) were read as the fits they are, every
    one failed at homing: the simulated cells' -15.7 V / -1.8 V were clamped to the myRIO's 0-5 V."""
    r = selftest.run(name, tmp_path, myrio=True)
    print(r.line())
    if r.detail:
        print(r.detail)
    if r.host_stalled:
        pytest.skip(r.line())
    assert r.ok, r.line()
