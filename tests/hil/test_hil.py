"""Hardware-in-the-loop scenarios (also `hopperd selftest`): daemon → serial → emulated bridge → plant, judged on MCAP."""

from __future__ import annotations

import pytest

from hopperd.tools import selftest


@pytest.mark.parametrize("name", list(selftest.SCENARIOS))
def test_scenario(name, tmp_path):
    r = selftest.run(name, tmp_path)
    print(r.line())  # one summary line per scenario (pytest -s / -rA shows it)
    if r.detail:
        print(r.detail)  # shown with the failure: the error and the daemon's log tail
    if r.host_stalled:
        pytest.skip(r.line())  # a timing FAULT the host's own stall over the same run explains (both figures)
    assert r.ok, r.line()
