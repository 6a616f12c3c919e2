"""Recording that cannot work is an alarm, not a footnote: unwritable directories, a disk that fills mid-run."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest
from mcap.reader import make_reader

from hopperd.client import DaemonError
from logs.reader import Recording
from hopperd.tools.harness import Daemon

root_only = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a read-only or tiny tmpfs needs root (CI runs as root)")


@pytest.fixture
def mount(tmp_path):
    """mount(name, options) → a fresh tmpfs at tmp_path/name; unmounted afterwards."""
    mounted = []

    def make(name: str, options: str):
        path = tmp_path / name
        path.mkdir()
        subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], check=True)
        mounted.append(path)
        return path

    yield make
    for path in mounted:
        subprocess.run(["umount", "-l", str(path)], check=False)


def _events(d, kind):
    return [e for e in d.call("events")["events"] if e["kind"] == kind]


@root_only
def test_a_read_only_directory_refuses_home_and_names_the_path(tmp_path, mount):
    ro = mount("ro", "ro,size=1m")
    d = Daemon(tmp_path, "recording.enabled=true", f"recording.directory={ro}")
    try:
        with pytest.raises(DaemonError) as e:
            d.call("home")
        assert e.value.code == "recording" and str(ro) in e.value.message and "EROFS" in e.value.message
        st = d.status()
        assert st["mode"] == "IDLE" and str(ro) in st["alarm"]
        assert [ev for ev in _events(d, "recording_error") if str(ro) in ev["message"]]
        with pytest.raises(DaemonError, match="cannot record"):
            d.call("record", action="start")
    finally:
        d.close()


def test_a_directory_below_a_file_refuses_home_and_the_override_runs_unrecorded(tmp_path):
    blocker = tmp_path / "not_a_dir"
    blocker.write_text("a file where the recordings should go\n")
    target = blocker / "rec"
    d = Daemon(tmp_path, "recording.enabled=true", f"recording.directory={target}")
    try:
        with pytest.raises(DaemonError) as e:
            d.call("home")
        assert str(target) in e.value.message and ("ENOTDIR" in e.value.message or "EEXIST" in e.value.message)
    finally:
        d.close()
    d = Daemon(tmp_path / "b", "recording.enabled=true", f"recording.directory={target}", "recording.required=false")
    try:
        d.home()  # explicitly allowed to run unrecorded, with a warning that says so
        assert [ev for ev in _events(d, "warning") if "without a recording" in ev["message"]]
    finally:
        d.close()


@root_only
def test_a_disk_filling_mid_run_leaves_an_indexed_file_and_names_the_rows_lost(tmp_path, mount):
    disk = mount("disk", "size=2m")
    d = Daemon(tmp_path, "recording.enabled=true", f"recording.directory={disk}", "recording.min_free_mb=0.6")
    try:
        d.call("record", action="start", note="fill the disk")
        d.home()
        d.call("start")
        d.wait_for(lambda: d.status()["alarm"], 90, "the recorder to stop at the low-space watermark", poll=0.2)
        # the recorder keeps draining and counts what it cannot record (it says so once a second)
        d.wait_for(lambda: (u := d.status()["recording"]["unrecorded"]) and u[1] - u[0] >= 500, 30,
                   "half a second of rows counted as not recorded", poll=0.1)
        status = d.status()
        assert status["mode"] == "RUNNING"  # the loop does not care
        (err,) = _events(d, "recording_error")
        assert "low disk space" in err["message"] and str(disk) in err["message"], err
        rec_status = status["recording"]
        assert not rec_status["active"] and rec_status["unrecorded"], rec_status
        # what is on the disk: one properly indexed file holding exactly the rows status calls durable
        (path,) = sorted(disk.glob("*.mcap"))
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics.channel_message_counts
        seqs = Recording(path).state(columns=["seq"])["seq"].astype(int)
        assert len(seqs) == rec_status["rows_durable"] and np.all(np.diff(seqs) == 1)
        # room again: the next file names the rows that were not recorded
        path.unlink()
        d.call("record", action="stop")
        d.call("record", action="start", note="after the room was made")
        d.wait_for(lambda: d.status()["recording"]["active"], 10, "a new file")
        d.call("stop")
        d.wait_mode("READY")
        d.call("record", action="stop")
        d.wait_for(lambda: not d.status()["recording"]["active"], 20, "the file closed")
    finally:
        d.close()
    (new,) = sorted(disk.glob("*.mcap"))
    rec = Recording(new)
    lost = [e for e in rec.events() if e["kind"] == "rows_lost" and "not recorded" in e["message"]]
    assert lost, rec.events()
    first_new = int(rec.state(columns=["seq"])["seq"][0])
    assert lost[0]["first_lost_seq"] == seqs[-1] + 1, (lost[0], seqs[-1])
    assert lost[0]["last_lost_seq"] < first_new
