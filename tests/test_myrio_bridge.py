"""The myRIO bridge: the ARM build of hal/bridge_firmware/myrio (NI Linux RT's ABI) under qemu-arm, its register file
fed by the rig's wiring, over UDP to the serial backend: the link, who may talk to it, and every way its enable
output comes down."""

from __future__ import annotations

import signal
import socket
import struct
import time

import pytest
import serial

from hal import serial_protocol as P
from hal.bridge_firmware import myrio_build
from hal.serial_backend import SerialBackend
from hal.types import Command
from hopperd import config as C
from sim_backend.devices.myrio_bridge import BASE, T_HEARTBEAT, MyrioBridge, R

pytestmark = pytest.mark.realtime

CFG = C.replace(C.load(), {"hal.serial.setpoint": "analog"})
# The kill tests' session: a watchdog of 0.5 s, so that this test process (on the fair scheduler, under a hog too)
# cannot trip it between enabling the drive and the kill; what they check is the kill's, not the watchdog's.
CFG_KILL = C.replace(CFG, {"hal.serial.watchdog_timeout": 0.5})


def test_the_arm_build_has_nilrt_s_abi():
    """ELF32 for ARM, EABI version 5 with the soft-float calling convention (softfp): what NI Linux RT's armel
    userland loads (a hard-float build would not)."""
    for sim in (True, False):
        head = myrio_build.build(sim=sim).read_bytes()[:52]
        assert head[:4] == b"\x7fELF" and head[4] == 1  # ELFCLASS32
        (e_machine,) = struct.unpack_from("<H", head, 18)
        (e_flags,) = struct.unpack_from("<I", head, 36)
        assert e_machine == 40  # EM_ARM
        assert e_flags & 0xFF000000 == 0x05000000  # EF_ARM_EABI_VER5
        assert e_flags & 0x200 and not e_flags & 0x400  # EF_ARM_ABI_FLOAT_SOFT, not _HARD


def test_udp_urls_are_checked_and_one_host_has_the_port():
    if "hal.urlhandler" not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append("hal.urlhandler")  # as hal.serial_backend's open() does
    for bad, why in (
        ("udp://127.0.0.1", "host and port"),
        ("udp://127.0.0.1:5555?speed=9", "unknown option"),
        ("udp://127.0.0.1:70000", "port"),
    ):
        with pytest.raises(serial.SerialException, match=why):
            serial.serial_for_url(bad)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    first = serial.serial_for_url(f"udp://127.0.0.1:{free}?local={free}")
    try:
        with pytest.raises(serial.SerialException, match="another hopperd on this PC"):
            serial.serial_for_url(f"udp://127.0.0.1:{free}?local={free}")
    finally:
        first.close()


@pytest.fixture
def rig():
    r = MyrioBridge.from_config(CFG)
    r.open()
    r.start()
    yield r
    r.stop()


def _reg(rig, name: str) -> int:
    return int(rig._mm[R[name] - BASE])


def _hello_from(addr: str, rig) -> bytes:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((addr, 0))
        s.settimeout(0.5)
        s.sendto(P.frame(P.hello_payload(CFG.hal.serial, 1000, 5000)), ("127.0.0.1", rig.bridge_port))
        try:
            return s.recv(2048)
        except TimeoutError:
            return b""


def test_only_the_lab_pc_opens_a_session(rig):
    """--lab-pc 127.0.0.1: a HELLO from 127.0.0.2 gets no answer; from the lab PC, a HELLO_ACK (and the samples)."""
    assert _hello_from("127.0.0.2", rig) == b""
    frames, _ = P.decode_all(_hello_from("127.0.0.1", rig))
    assert frames and frames[0][0] == P.T_HELLO_ACK


class Host:
    """The serial backend over udp:// to the program, commanding `i_set` enabled. This test process runs on the fair
    scheduler: under a hog it can stall past the command watchdog, which then trips as it must; the host re-arms it
    (one disabling COMMAND) and counts it, since the tests here are about what follows."""

    def __init__(self, rig, i_set: float = 0.5, cfg=CFG):
        self.be = SerialBackend.from_config(cfg, port=rig.port)
        self.be.open()
        self.c = Command()
        self.c.enable, self.c.i_set = True, i_set
        self.rearmed = 0
        self.t_sent = time.monotonic()
        self.s = self.be.read()

    def step(self) -> None:
        self.s = self.be.read()
        c = self.c
        c.seq += 1
        c.enable = not (self.s.status & 0x2 and c.enable)  # the watchdog tripped: re-arm it with one disable
        self.rearmed += not c.enable
        self.be.write(c)
        self.t_sent = time.monotonic()
        time.sleep(0.0005)

    def until(self, what, timeout: float = 10.0) -> None:
        t_end = time.monotonic() + timeout
        while not what():
            assert time.monotonic() < t_end, f"not reached in {timeout} s (watchdog re-armed {self.rearmed} times)"
            self.step()


def _enabled_session(rig, cfg=CFG) -> Host:
    host = Host(rig, cfg=cfg)
    host.until(lambda: rig.enabled)
    return host


def test_a_session_enables_the_drive_and_drives_the_set_value(rig):
    host = _enabled_session(rig)
    try:
        host.until(lambda: rig.enabled and abs(rig.i_escon - 0.5) < 0.02)  # the ESCON's map of the AO0 volts
        s = host.s
        assert s.ready and s.acc_z > 0  # Ready on MXP A DIO0, the MPU-6050 read through the FPGA's I2C block
        assert host.be.counters()["corrupt"] == 0
    finally:
        host.be.close()


def test_sigterm_drives_the_outputs_safe(rig):
    host = _enabled_session(rig, CFG_KILL)
    assert _reg(rig, "RIO_DIOC_70OUT") & 0x01
    rig.kill(signal.SIGTERM)
    assert rig.proc.wait(10.0) == 0
    assert not _reg(rig, "RIO_DIOC_70OUT") & 0x01  # the enable line itself, in the register file
    assert _reg(rig, "RIO_AOC_0VAL") == 0
    host.be.close()


def test_sigkill_leaves_enable_high_and_the_heartbeat_gate_drops_it(rig):
    """SIGKILL runs nothing: the register file keeps enable high and the heartbeat stops; the monostable then drops
    enable at the ESCON t_W after the last edge (the gate's model: plus this rig's period and how late the period
    that saw it started)."""
    host = _enabled_session(rig, CFG_KILL)
    t_kill = time.monotonic()
    rig.kill(signal.SIGKILL)
    rig.proc.wait(10.0)
    edges = rig.heartbeat_edges
    t_end = time.monotonic() + 2.0
    while rig.enabled or not rig.falls or rig.falls[-1][0] < t_kill:
        assert time.monotonic() < t_end, "enable still on at the ESCON 2 s after the kill"
        time.sleep(0.0005)
    t_fall, why = rig.falls[-1]
    assert why == "heartbeat" and _reg(rig, "RIO_DIOC_70OUT") & 0x01  # the line is stuck high: only the gate cut it
    assert rig.heartbeat_edges == edges  # a dead program toggles nothing
    t_edge = rig._word(R["MYRIO_SIM_HB_T_NS"], "<u8") * 1e-9
    assert T_HEARTBEAT <= t_fall - t_edge <= T_HEARTBEAT + rig.dt + rig.cut_late, (t_fall - t_edge, rig.cut_late)
    host.be.close()


def test_a_silent_host_trips_the_command_watchdog(rig):
    """hopperd killed: no more COMMANDs; the program's watchdog drives the enable line low one timeout after the
    sample the last COMMAND answered (by its own clock: wd_trip_since), and the line falls within that timeout of the
    last COMMAND, plus the program's tick and its own and this rig's measured stalls. (A stall of the program past
    t_W may have cut enable at the gate first, which is the gate's job; the line is what the watchdog drives.)"""
    host = _enabled_session(rig)
    t_last = host.t_sent  # the last COMMAND
    rig.reset_gaps()
    t_end = t_last + 2.0
    while not rig.line_falls or rig.line_falls[-1] < t_last:
        assert time.monotonic() < t_end, "the enable line still high 2 s after the last command"
        time.sleep(0.0005)
    t_fall = rig.line_falls[-1]
    wd = CFG.hal.serial.watchdog_timeout
    slack = 100e-6 + rig.program_gap_max + rig.dt + rig.late_max
    assert t_fall - t_last <= wd + slack, (t_fall - t_last, wd, rig.program_gap_max, rig.late_max)
    st = rig.state()
    assert st["wd_trips"] >= 1 and not st["enabled"]  # it was the watchdog (it may have counted before t_last)
    since = st["wd_trip_since_us"] * 1e-6  # its own figure: never early, late by at most its tick and its stalls
    assert wd <= since <= wd + 100e-6 + rig.program_gap_max, (since, wd, rig.program_gap_max)
    host.be.close()


def _sock(addr: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((addr, 0))
    s.settimeout(0.5)
    return s


def _latest_t_us(s: socket.socket) -> int:
    """The t_us of the newest SAMPLE this socket holds now (what a host's COMMAND answers); waits for one if none."""
    t_us = -1
    s.settimeout(1.0)
    data = [s.recv(2048)]
    s.setblocking(False)  # then what is there now, no more (a timeout socket would wait for the next datagram)
    while True:
        try:
            data.append(s.recv(2048))
        except BlockingIOError:
            break
    for f in P.decode_all(b"".join(data))[0]:
        if f[0] == P.T_SAMPLE:
            t_us = P.SAMPLE.unpack_from(f)[2]
    assert t_us >= 0, "no sample"
    return t_us


def _command(s: socket.socket, rig, seq: int, enable: bool, t_ref: int) -> None:
    payload = P.COMMAND.pack(P.T_COMMAND, seq, 500, int(enable), 0, t_ref)
    s.sendto(P.frame(payload), ("127.0.0.1", rig.bridge_port))


def _wait(what, timeout: float = 2.0, why: str = "") -> None:
    t_end = time.monotonic() + timeout
    while not what():
        assert time.monotonic() < t_end, why
        time.sleep(0.001)


def test_commands_count_only_from_the_peer_the_last_hello_pinned(rig):
    """The lab PC's session is pinned to its HELLO's address and port: a COMMAND from another port of the same PC is
    dropped before the core, fresh as it is; a new HELLO from that port takes the link over (a restarted hopperd)."""
    a, b = _sock(), _sock()
    hello = P.frame(P.hello_payload(CFG.hal.serial, 1000, 50_000))
    try:
        a.sendto(hello, ("127.0.0.1", rig.bridge_port))
        _wait(lambda: rig.state()["hellos"] == 1, why="no session")
        _command(b, rig, 1, True, _latest_t_us(a))  # a fresh stamp, from the wrong port
        _wait(lambda: rig.state()["dropped"] == 1, why="the COMMAND from another port was not dropped")
        assert not rig.enable_out and rig.state()["rx_frames"] == 0
        seq = 2
        t_end = time.monotonic() + 2.0
        while not rig.enable_out:  # the same COMMAND from the pinned peer is applied
            assert time.monotonic() < t_end, "the pinned peer's COMMAND was not applied"
            _command(a, rig, seq, True, _latest_t_us(a))
            seq += 1
        b.sendto(hello, ("127.0.0.1", rig.bridge_port))  # b takes the link over (its HELLO disables the drive)
        _wait(lambda: rig.state()["hellos"] == 2, why="the new HELLO was not taken")
        t_ref = _latest_t_us(b)
        dropped = rig.state()["dropped"]
        _command(a, rig, seq + 1, True, t_ref)  # the old peer is not heard any more
        _wait(lambda: rig.state()["dropped"] == dropped + 1, why="the old peer's COMMAND was not dropped")
        _command(b, rig, seq + 2, True, t_ref)  # the new one is: its COMMAND is the last applied
        _wait(lambda: rig.state()["last_cmd_seq"] == seq + 2, why="the new peer's COMMAND was not applied")
    finally:
        a.close()
        b.close()


def test_the_myrio_bridge_is_configured_as_the_rig_wires_it():
    for sets, why in (
        (["hal.backend=serial", "hal.serial.port=sim-myrio", "hal.serial.setpoint=analog"], "sim.clock wallclock"),
        (["hal.backend=serial", "hal.serial.port=sim-myrio", "sim.clock=wallclock"], "needs analog"),
    ):
        with pytest.raises(C.ConfigError, match=why):
            C.load(overrides=C.assignments(sets))


def test_the_simulated_sensor_voltages_fit_the_myrio_inputs():
    """The rig's signals into the myRIO: the amplified load cells and the pots on MXP A (0..5 V), the ESCON's monitor
    on MSP C (+-10 V). The simulated test bed's voltages at rest must be readable there, and the load cells' over a
    default hop too. Before: (3.4)/(3.8) read as printed put the rest voltages at -15.7 V and -1.8 V; read as the
    calibration fits they are, at 0.56 V and 0.06 V."""
    from control import calibration as K
    from control.core import ControlCore
    from sim_backend.physics.machine import SimMachine
    from sim_backend.physics.simulate import simulate

    cfg = C.load()
    s = SimMachine(cfg, seed=1).tick()
    assert -10.0 <= s.u_imon <= 10.0
    for name in ("u_pot", "u_lc_dt", "u_lc_grf"):
        assert 0.0 <= getattr(s, name) <= 5.0, (name, getattr(s, name))
    tr = simulate(cfg, ControlCore.from_config(cfg), 5.0, seed=1)
    lc, lg, g = cfg.calibration.load_cell_dt, cfg.calibration.load_cell_grf, cfg.testbed.g
    u_dt = [K.f_dt_volts(f, lc, g) for f in (tr.f_cable.min(), tr.f_cable.max())]
    u_grf = [K.f_grf_volts(f, lg, g) for f in (tr.f_grf.min(), tr.f_grf.max())]
    assert 0.0 < u_dt[0] and u_dt[1] < 5.0 and 0.0 <= u_grf[0] and u_grf[1] < 5.0, (u_dt, u_grf)
