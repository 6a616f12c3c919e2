"""Unit tests of the bridge firmware's C core on the host build (ctypes): constants, framing, HELLO, COMMAND, set value, watchdog, sampler, IMU."""

from __future__ import annotations

import ctypes
import os
import random
import re
import struct

import pytest

from hal import serial_protocol as P
from hal.bridge_firmware import host
from hal.bridge_firmware.host import MODE_ANALOG, MODE_PWM, HostFirmware
from hopperd import config as C

HELLO_OK = dict(version=1, rate=1000, mode=P.SETPOINT_ANALOG, i_max_ma=10500, v_minus=-10000, v_plus=10000,
                d_minus=1000, d_plus=9000, pwm_hz=5000, wd_us=5000)


def hello(**over) -> bytes:
    h = dict(HELLO_OK, **over)
    return P.frame(P.HELLO.pack(P.T_HELLO, h["version"], h["rate"], h["mode"], h["i_max_ma"], h["v_minus"], h["v_plus"],
                                h["d_minus"], h["d_plus"], h["pwm_hz"], h["wd_us"]))


def command(seq: int, i_ma: int, enable: int, wd_us: int = 0) -> bytes:
    return P.frame(P.COMMAND.pack(P.T_COMMAND, seq, i_ma, enable, wd_us))


class Board:
    """A powered board with the firmware: send bytes, advance its clock, decode what it sends."""

    def __init__(self, **kw):
        self.fw = HostFirmware(**kw)
        self.t = 0
        self.acks: list[tuple] = []
        self.samples: list[tuple] = []
        self.dec = P.FrameDecoder(self._frame)

    def _frame(self, buf, n):
        if buf[0] == P.T_HELLO_ACK:
            self.acks.append(P.HELLO_ACK.unpack_from(buf, 0))
        elif buf[0] == P.T_SAMPLE:
            self.samples.append(P.SAMPLE.unpack_from(buf, 0))

    def send(self, wire: bytes) -> None:
        assert self.fw.rx(wire) == len(wire)

    def poll(self, dt_us: int = 0) -> None:
        self.t += dt_us
        wire = self.fw.poll(self.t)
        self.dec.feed(wire, len(wire))

    def state(self) -> dict:
        return self.fw.state()

    def session(self, **over) -> None:
        self.send(hello(**over))
        self.poll()
        assert self.acks[-1][2] == P.ACK_OK, self.acks[-1]

    def out(self, name: str) -> int:
        return self.fw.out(name)


@pytest.fixture
def board():
    return Board()


# --------------------------------------------------------------------------- constants and framing
def _c_defines() -> dict[str, int]:
    text = open(os.path.join(os.path.dirname(host.__file__), "bridge_proto.h")).read()
    return {m[1]: int(m[2], 0) for m in re.finditer(r"#define BRIDGE_(\w+)\s+(0x[0-9A-Fa-f]+|\d+)\b", text)}


def test_protocol_constants_equal_in_the_c_header_and_serial_protocol():
    c = _c_defines()
    py = {name: getattr(P, name) for name in dir(P)
          if re.fullmatch(r"(T|ACK|CH|FLAG|SETPOINT)_[A-Z_0-9]+|PROTOCOL_VERSION|CRC_LEN|MAX_DECODED|DUTY_SCALE", name)}
    assert py and set(py) <= set(c), f"missing in bridge_proto.h: {sorted(set(py) - set(c))}"
    assert {k: c[k] for k in py} == py
    for name in ("HELLO", "HELLO_ACK", "COMMAND", "SAMPLE"):
        assert c[f"LEN_{name}"] == getattr(P, name).size, name


def test_the_built_library_speaks_the_same_version(board):
    assert board.fw.protocol_version == P.PROTOCOL_VERSION


def test_crc_is_ccitt_false_and_frames_match_the_python_encoder():
    lib = HostFirmware().lib
    lib.bridge_crc16.restype = ctypes.c_uint16
    lib.bridge_crc16.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
    lib.bridge_frame.restype = ctypes.c_size_t
    lib.bridge_frame.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_char_p]
    assert lib.bridge_crc16(b"123456789", 9) == 0x29B1
    rng = random.Random(1)
    out = ctypes.create_string_buffer(300)
    for n in list(range(0, 40)) + [100, 200, 252]:
        payload = bytes(rng.choice((0, rng.randrange(256))) for _ in range(n))
        assert lib.bridge_crc16(payload, n) == P.crc16(payload)
        k = lib.bridge_frame(payload, n, out)
        assert out.raw[:k] == P.frame(payload), n


# --------------------------------------------------------------------------- HELLO
def test_hello_is_answered_and_the_first_sample_goes_out_with_it():
    b = Board(channels=P.CH_POT_C2)
    b.poll(1000)
    assert not b.samples and not b.acks  # nothing before a HELLO
    b.session()
    _, ver, result, rate, channels, fwv = b.acks[-1]
    assert (ver, result, rate, channels) == (P.PROTOCOL_VERSION, P.ACK_OK, 1000, P.CH_POT_C2) and fwv == 0x00010000
    assert len(b.samples) == 1 and b.samples[0][1] == 0 and b.samples[0][15] == P.FLAG_CONFIGURED
    st = b.state()
    assert st["configured"] and st["wd_us"] == 5000 and st["period_us"] == 1000
    assert b.out("enable") == 0 and b.out("analog_uv") == 0  # 0 A at the analog map's mid point


def test_a_different_protocol_version_is_refused(board):
    board.send(hello(version=2))
    board.poll()
    assert board.acks[-1][1:3] == (P.PROTOCOL_VERSION, P.ACK_BAD_VERSION)
    board.poll(5000)
    assert not board.samples and not board.state()["configured"]


@pytest.mark.parametrize("over", [
    dict(i_max_ma=0), dict(i_max_ma=2**31 + 5), dict(v_minus=10000, v_plus=10000), dict(v_plus=10001), dict(v_minus=-20000),
    dict(mode=2), dict(rate=0), dict(rate=20000), dict(wd_us=0), dict(wd_us=2_000_000),
    dict(mode=P.SETPOINT_PWM, d_plus=10001), dict(mode=P.SETPOINT_PWM, d_minus=5000, d_plus=5000),
    dict(mode=P.SETPOINT_PWM, pwm_hz=5), dict(mode=P.SETPOINT_PWM, pwm_hz=6000),
])
def test_bad_configurations_are_refused_and_the_drive_stays_off(board, over):
    board.session()
    board.send(command(1, 2000, 1))
    board.poll(1000)
    assert board.out("enable") == 1
    board.send(hello(**over))
    board.poll(1000)
    assert board.acks[-1][2] == P.ACK_BAD_CONFIG
    st = board.state()
    assert not st["configured"] and board.out("enable") == 0 and board.out("setpoint_mode") == -1
    board.send(command(2, 2000, 1))
    board.poll(1000)
    assert board.out("enable") == 0 and board.state()["rx_bad_values"] == 1


def test_a_board_without_a_dac_refuses_the_analog_set_value():
    b = Board(modes=MODE_PWM)
    b.send(hello(mode=P.SETPOINT_ANALOG))
    b.poll()
    assert b.acks[-1][2] == P.ACK_BAD_CONFIG
    b.session(mode=P.SETPOINT_PWM)
    assert Board(modes=MODE_ANALOG).fw.state()["configured"] == 0


# --------------------------------------------------------------------------- COMMAND and set value
@pytest.mark.parametrize("i_ma,uv", [(0, 0), (5250, 5_000_000), (-10500, -10_000_000), (50000, 10_000_000),
                                     (-2**31, -10_000_000), (1, 952)])
def test_analog_set_value_scaling_and_clamping(board, i_ma, uv):
    board.session()
    board.send(command(1, i_ma, 1))
    board.poll(1000)
    assert board.out("enable") == 1 and board.out("setpoint_mode") == P.SETPOINT_ANALOG
    assert board.out("analog_uv") == uv
    assert board.state()["i_driven_ma"] == max(-10500, min(10500, i_ma))


@pytest.mark.parametrize("i_ma,ppm", [(0, 500_000), (5250, 700_000), (-10500, 100_000), (99999, 900_000), (2625, 600_000)])
def test_pwm_set_value_scaling_and_clamping(board, i_ma, ppm):
    board.session(mode=P.SETPOINT_PWM)
    board.send(command(1, i_ma, 1))
    board.poll(1000)
    assert board.out("setpoint_mode") == P.SETPOINT_PWM and board.out("pwm_hz") == 5000
    assert board.out("pwm_ppm") == ppm


def test_inverted_map_and_disabled_drive_asks_for_zero(board):
    board.session(v_minus=2000, v_plus=-6000, i_max_ma=4000)  # +2 V at -4 A, -6 V at +4 A
    board.send(command(1, 4000, 1))
    board.poll(1000)
    assert board.out("analog_uv") == -6_000_000
    board.send(command(2, 4000, 0))
    board.poll(1000)
    assert board.out("enable") == 0 and board.out("analog_uv") == -2_000_000  # the map's 0 A
    assert board.state()["i_driven_ma"] == 0


def test_commands_are_echoed_and_bad_ones_counted(board):
    board.send(command(1, 1000, 1))  # before any HELLO
    board.poll()
    assert board.state()["rx_bad_values"] == 1 and board.out("enable") == 0
    board.session()
    board.send(command(7, 3000, 1))
    board.poll(1000)
    s = board.samples[-1]
    assert s[16] == 7 and s[17] == 3000 and s[15] & P.FLAG_ENABLED
    board.send(command(8, 3000, 2))  # enable must be 0 or 1
    board.send(command(9, 3000, 1, wd_us=5_000_000))  # watchdog above 1 s
    board.send(P.frame(P.HELLO_ACK.pack(P.T_HELLO_ACK, 1, 0, 1000, 0, 0)))  # a bridge-to-host frame
    board.send(b"\x00\x05\x01\x02\x00")  # junk
    payload = P.COMMAND.pack(P.T_COMMAND, 10, 3000, 1, 0)
    bad_crc = (P.crc16(payload) ^ 0x0100).to_bytes(2, "big")
    board.send(b"\x00" + P.cobs_encode(payload + bad_crc) + b"\x00")  # a CRC error
    board.poll(1000)
    st = board.state()
    assert st["rx_bad_values"] == 1 + 3 and st["dec_crc_errors"] == 1 and st["dec_malformed"] == 1
    assert board.samples[-1][18] == 1 + 3 + 2  # rx_bad on the wire: refused + corrupt
    assert board.samples[-1][16] == 7  # none of them applied


# --------------------------------------------------------------------------- watchdog
def test_the_watchdog_cuts_the_drive_within_its_timeout_and_stays_latched(board):
    board.session()
    for k in range(1, 20):
        board.send(command(k, 4000, 1))
        board.poll(1000)
    assert board.out("enable") == 1
    t_last = board.state()["last_cmd_us"]
    cut = None
    for _ in range(200):  # no more commands: service the board every 50 us
        board.poll(50)
        if board.out("enable") == 0:
            cut = board.t - t_last
            break
    assert cut is not None and 5000 < cut <= 5050  # timeout 5 ms; cut at the first check past it
    st = board.state()
    assert st["wd_latched"] and st["wd_trips"] == 1 and st["i_driven_ma"] == 0 and board.out("analog_uv") == 0
    board.poll(1000)
    assert board.samples[-1][15] & P.FLAG_WATCHDOG and not board.samples[-1][15] & P.FLAG_ENABLED
    board.send(command(100, 4000, 1))  # the link comes back still asking for current
    board.poll(1000)
    assert board.out("enable") == 0  # latched
    board.send(command(101, 0, 0))  # re-arm
    board.send(command(102, 4000, 1))
    board.poll(1000)
    assert board.out("enable") == 1 and not board.state()["wd_latched"]


def test_a_repeated_sequence_number_does_not_feed_the_watchdog(board):
    board.session()
    board.send(command(1, 1000, 1))
    board.poll(1000)
    for _ in range(10):
        board.send(command(1, 1000, 1))  # a stuck host repeating its last frame
        board.poll(1000)
    assert board.out("enable") == 0 and board.state()["wd_trips"] == 1


def test_a_command_can_change_the_watchdog_timeout(board):
    board.session()
    board.send(command(1, 1000, 1, wd_us=20000))
    board.poll(1000)
    board.poll(15000)
    assert board.out("enable") == 1
    board.poll(6000)
    assert board.out("enable") == 0


def test_a_new_hello_disables_the_drive(board):
    board.session()
    board.send(command(1, 1000, 1))
    board.poll(1000)
    board.session()
    assert board.out("enable") == 0 and board.state()["seq"] == 1  # sequence restarts with the session


# --------------------------------------------------------------------------- sampler and inputs
def test_sampler_period_inputs_and_resync(board):
    fw = board.fw
    fw.set(adc_pot=1_250_000, adc_lc_dt=-432_100, adc_lc_grf=50_000, adc_imon=800_000, adc_pot_c2=7,
           ready=1, encoder=99, acc_x=-3, acc_y=4, acc_z=2048, gyr_x=-32768, gyr_y=32767, gyr_z=1)
    board.session()
    board.poll(999)
    assert len(board.samples) == 1  # not due yet
    board.poll(1)
    s = board.samples[-1]
    assert s[1:3] == (1, 1000)
    assert s[3:8] == (1_250_000, -432_100, 50_000, 800_000, 0)  # no second pot on this board
    assert s[8:14] == (-3, 4, 2048, -32768, 32767, 1) and s[14] == 0  # no encoder channel
    assert s[15] == P.FLAG_CONFIGURED | P.FLAG_READY
    board.poll(500_000)  # held up half a second: one sample, no burst, no sequence gap
    assert board.samples[-1][1] == 2 and board.state()["resyncs"] == 1
    board.poll(1000)
    assert board.samples[-1][1:3] == (3, 501_000 + 1000)


def test_a_clock_that_jumps_back_or_far_ahead_restarts_the_sampler(board):
    board.session()
    board.t -= 10_000  # the board clock went back 10 ms
    board.poll(0)
    assert board.samples[-1][1] == 1 and board.state()["resyncs"] == 1
    board.poll(1000)
    assert board.samples[-1][1] == 2
    board.poll(2**31 + 5000)  # a stall longer than half the clock's range
    assert board.samples[-1][1] == 3 and board.state()["resyncs"] == 2


def test_mpu6050_is_configured_to_the_hosts_full_scale_and_read_back():
    cfg = C.load()
    b = Board()
    fsel = {2: 0, 4: 1, 8: 2, 16: 3}[cfg.calibration.imu.accel_range_g]
    gsel = {250: 0, 500: 1, 1000: 2, 2000: 3}[cfg.calibration.imu.gyro_range_dps]
    assert b.fw.mpu_register(0x6B) == 0x01  # awake, PLL clock
    assert b.fw.mpu_register(0x1C) == fsel << 3 and b.fw.mpu_register(0x1B) == gsel << 3
    b.fw.set(acc_z=2048, gyr_y=-100)
    b.session()
    assert b.samples[-1][10] == 2048 and b.samples[-1][12] == -100 and b.state()["imu_ok"]
    b.fw.set(i2c_fail=1, acc_z=1000)  # the IMU drops off the bus
    b.poll(1000)
    b.poll(1000)
    assert b.samples[-1][10] == 2048 and b.state()["imu_errors"] == 1  # last reading kept
    b.fw.set(i2c_fail=0)
    b.poll(1000)
    assert b.samples[-1][10] == 2048  # not looked for again before the retry interval
    b.poll(100_000)
    b.poll(1000)
    assert b.samples[-1][10] == 1000 and b.state()["imu_ok"]


def test_sample_payload_is_exactly_the_python_layout(board):
    board.session()
    board.poll(1000)
    wire = board.fw.poll(board.t + 1000)
    got, dec = P.decode_all(wire)
    assert dec.corrupt == 0 and len(got) == 1 and len(got[0]) == P.SAMPLE.size
    assert struct.unpack_from("<B", got[0])[0] == P.T_SAMPLE
