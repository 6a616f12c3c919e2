"""`hopperd sim` as users run it: the same seed gives the same run, any FAULT means a non-zero exit with its reason, and
the CLI finds it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from control.row import Mode
from logs.reader import Recording

pytestmark = pytest.mark.process

# Wall-clock timing columns: the only ones two runs of the virtual-time test bed may differ in.
TIMING_COLUMNS = {"wake_us", "compute_us", "overruns", "missed"}


def _env(tmp_path) -> dict:
    return dict(os.environ, XDG_RUNTIME_DIR=str(tmp_path))  # this test's own per-user simulator socket


def _sim(tmp_path, *sets: str, duration: float = 2.0, record: bool = True):
    rec = tmp_path / "rec"
    args = [sys.executable, "-m", "hopperd", "sim", "--duration", str(duration)]
    if record:
        args += ["--record", str(rec)]
    for s in sets:
        args += ["--set", s]
    r = subprocess.run(args, capture_output=True, text=True, timeout=240, env=_env(tmp_path))
    return r, rec


def _state(rec_dir) -> dict:
    parts = [Recording(p).state() for p in sorted(rec_dir.glob("*.mcap"))]
    assert parts, f"no recording in {rec_dir}"
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_two_runs_with_the_same_seed_record_identical_state(tmp_path):
    runs = []
    for k, pace in enumerate((1, 4)):  # and whatever the pace: virtual time is the same physics sooner
        r, rec = _sim(tmp_path / f"run{k}", "sim.seed=7", f"loop.pace={pace}")
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        runs.append(_state(rec))
    assert set(runs[0]) == set(runs[1])
    assert runs[0]["tick"][0] == runs[1]["tick"][0], "the recordings start at different ticks"
    # a file ends when the daemon does (wall-clock): compare the ticks both hold, which must span the script
    n = min(len(r["tick"]) for r in runs)
    a, b = ({k: v[:n] for k, v in r.items()} for r in runs)
    assert np.array_equal(a["tick"], b["tick"]) and np.all(np.diff(a["tick"]) == 1)
    modes = a["mode"].astype(int)
    assert {1, 2, 3, 4} <= set(np.unique(modes)), "homing, ready, running, stopping: the whole script"
    assert modes[-1] == 2 and 4 in modes[np.flatnonzero(modes == 3)[-1] :], "both end READY after the stop"
    differ = [c for c in a if c not in TIMING_COLUMNS and not np.array_equal(a[c], b[c], equal_nan=True)]
    assert not differ, {c: int(np.argmax(a[c] != b[c])) for c in differ}
    # and they are not identical by accident: another seed changes the noisy sensors
    r, rec = _sim(tmp_path / "other", "sim.seed=8", "loop.pace=4")
    c = _state(rec)
    n = min(len(c["tick"]), len(a["tick"]))
    assert not np.array_equal(a["raw_u_pot"][:n], c["raw_u_pot"][:n])


def test_a_fault_exits_non_zero_and_names_the_reason(tmp_path):
    # the hip rises above this during the hops: the range check faults the run
    r, _ = _sim(tmp_path, "safety.x_h_max=0.3", duration=3.0, record=False)
    out = r.stdout + r.stderr
    assert r.returncode == 1, out[-2000:]
    assert "hopperd sim: FAULT:" in r.stderr and "x_h" in r.stderr, r.stderr[-2000:]
    assert "Traceback" not in out
    assert "ESTOP" not in out  # nobody asked for one: no unexplained e-stop at the shutdown


def test_a_clean_run_exits_zero_without_an_unexplained_estop(tmp_path):
    r, rec = _sim(tmp_path, duration=3.0)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-2000:]
    assert "ESTOP" not in out and "Traceback" not in out
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith(("RUNNING", "READY", "STOPPING"))]
    assert lines and all(("phase=" in ln) == ln.startswith("RUNNING") for ln in lines), lines
    st = _state(rec)
    assert np.all(np.diff(st["seq"]) == 1)  # a complete recording


def test_homing_takes_up_a_slack_cable_before_the_leg_hops(tmp_path):
    """sim.cable_slack 14 mm (the thesis' (3.24) as printed leaves that at rest): homing pulls the carriage through
    the slack, the drive-train force staying below homing.slack_force until the cable is taut, then the run hops."""
    r, rec = _sim(tmp_path, "sim.cable_slack=0.014", duration=3.0)
    assert r.returncode == 0, (r.stdout + r.stderr)[-2000:]
    st = _state(rec)
    modes = st["mode"].astype(int)
    homing = np.flatnonzero(modes == int(Mode.HOMING))
    assert homing.size and int(Mode.RUNNING) in modes[homing[-1] :], "homed, then ran"
    x_bs, f_dt = st["x_bs"][homing], st["f_dt"][homing]
    assert x_bs[0] == 0.0 and x_bs[-1] == pytest.approx(0.014, abs=1e-3), "the carriage travelled the slack"
    assert np.max(f_dt[x_bs < 0.013]) < 5.0, "no force while the cable is slack"
    phase = st["phase"][modes == int(Mode.RUNNING)].astype(int)
    assert np.count_nonzero(np.diff(phase) != 0) >= 2, "it hops: PUSH and FALL alternate"


def test_status_finds_a_running_sim_daemon_without_flags(tmp_path):
    env = _env(tmp_path)
    log = open(tmp_path / "daemon.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "hopperd", "run", "--sim", "--set", "recording.enabled=false"],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    try:
        sock = tmp_path / f"hopperd-sim-{os.getuid()}.sock"
        deadline = time.monotonic() + 60
        while not sock.exists():
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "daemon.log").read_text()
            time.sleep(0.05)
        r = subprocess.run(
            [sys.executable, "-m", "hopperd", "status"], capture_output=True, text=True, env=env, timeout=30
        )
        assert r.returncode == 0, r.stderr
        status = json.loads(r.stdout)
        assert status["mode"] == "IDLE" and status["timing"] == "virtual"
    finally:
        proc.terminate()
        proc.wait(20)
        log.close()


def test_ctrl_c_at_the_terminal_stops_the_leg_and_ends_cleanly(tmp_path):
    """Ctrl-C signals the whole foreground process group: loop and recorder included. Before, both died of it
    (tracebacks, FAULT 'RT loop process died', a recorder restarted); now the supervisor alone acts on it."""
    import signal

    rec = tmp_path / "rec"
    p = subprocess.Popen(
        [sys.executable, "-m", "hopperd", "sim", "--duration", "60", "--record", str(rec)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_env(tmp_path),
        start_new_session=True,
    )  # its own process group, as a terminal's foreground job
    import threading

    give_up = threading.Timer(60.0, p.kill)  # never RUNNING: the read below ends at EOF and the test fails
    give_up.start()
    seen = []
    for line in p.stdout:
        seen.append(line)
        if "-> RUNNING" in line:
            break
    give_up.cancel()
    assert "-> RUNNING" in "".join(seen), "".join(seen)[-3000:]
    os.killpg(p.pid, signal.SIGINT)
    out, _ = p.communicate(timeout=60)
    text = "".join(seen) + out
    assert p.returncode == 0, text[-3000:]
    assert "Traceback" not in text and "hopperd: fault" not in text and "FAULT:" not in text and "died" not in text, (
        text[-3000:]
    )
    assert "RUNNING -> STOPPING" in text and "STOPPING -> READY" in text, text[-2000:]
    st = _state(rec)
    assert int(st["mode"][-1]) == Mode.READY and np.all(np.diff(st["tick"]) == 1), "the file closed, READY at its end"
