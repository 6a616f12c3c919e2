"""DAQ-bridge emulator: the bridge firmware's behaviour over a pty, with a pluggable device model and fault injection.

It speaks `hal.serial_protocol` on the master side of a pseudo-terminal (`os.openpty`); the
host opens `emulator.port` (the slave) with pyserial exactly as it opens /dev/ttyACM0. Like
the real bridge it answers HELLO, streams one SAMPLE per period, applies COMMANDs through the
set-value path (bridge: mA -> volts or duty with the HELLO's map; ESCON: 12-bit analog input
and its ESCON Studio map back to amperes) and runs the device-side watchdog: no new command
for the watchdog timeout while enabled -> enable low, set value 0, WATCHDOG flag, until a
command with enable = 0 re-arms it.

Device model (pluggable): any object with ``step(i_set, enable, dt) -> sample`` where
`i_set` [A] is the set value the ESCON sees, `enable` its enable input, and the result has
the raw `hal.types.Sample` fields (u_pot, u_lc_dt, u_lc_grf, u_imon, ready, acc_*, gyr_*,
u_pot_c2, enc_m). `FirstOrderDrive` is a trivial stand-in (current lag, constant sensors).
Hooking up the plant simulator is one line, with any lock-step `hal.Backend` (the
simulator's `SimBackend` in lock-step clock mode)::

    emu = DaqBridgeEmulator.from_config(cfg, model=LockstepBackendModel(SimBackend(...))).start()
    backend = SerialBackend.from_config(cfg, port=emu.port)   # the daemon's hal.backend = "serial"

The plant then advances one control tick per bridge period on the emulator's wall clock,
and the daemon talks to it through the pty exactly as to the real bridge.

Timing: `start()` runs it in a thread at `rate_hz` on wall-clock time (absolute deadlines,
catch-up after a short stall, resync after a long one without skipping sequence numbers);
without `start()`, a test calls `tick()` to advance exactly one period on device time.

Fault injection (`inject(kind, count)`, applied to the next sample frames; `expected` holds
what the host must count): "bitflip" (one 0->1 bit in the stuffed bytes), "truncate" (frame
cut short), "concat" (two frames with the delimiters between them lost: one bad frame, two
samples missing), "garbage" (a random burst between frames), "silence" (frames not sent),
"hold" (frames withheld, then sent in one burst: no error), `set_loss(fraction)` (every
frame dropped at exactly that rate), and `unplug()` (the master side closed, as a pulled
USB cable; the device keeps running, so its watchdog can be watched dropping the current).
"""

from __future__ import annotations

import array
import collections
import fcntl
import os
import random
import termios
import threading
import time
import tty

from hal import escon
from hal import serial_protocol as P
from hal.types import Command, Sample

_U32 = 0xFFFFFFFF
_I32_MAX = 0x7FFFFFFF
_I16_MAX = 0x7FFF


def _i32(x: float) -> int:
    v = int(round(x))
    return _I32_MAX if v > _I32_MAX else (-_I32_MAX - 1 if v < -_I32_MAX - 1 else v)


def _i16(x: int) -> int:
    v = int(x)
    return _I16_MAX if v > _I16_MAX else (-_I16_MAX - 1 if v < -_I16_MAX - 1 else v)


# --------------------------------------------------------------------------- device models
class FirstOrderDrive:
    """Stand-in device: ESCON current as a first-order lag on the set value, sensors constant, IMU at rest.

    `i_act` follows `i_set` (0 when disabled) with time constant `tau_i` (PHYSICS 2.5),
    exact discretisation i += (i_set - i)(1 - exp(-dt/tau)); the monitor reports it through
    the ESCON's analog output scaling. `fault` = True models a drive fault (Ready low, no
    current), `sag_fraction` a sagging supply (actual = fraction x set value).
    """

    def __init__(self, tau_i: float, a_per_v: float, u_offset: float, u_min: float, u_max: float,
                 accel_counts_per_g: float, *, u_pot: float = 0.0, u_lc_dt: float = 0.0, u_lc_grf: float = 0.0):
        self.tau_i = tau_i
        self.a_per_v, self.u_offset, self.u_min, self.u_max = a_per_v, u_offset, u_min, u_max
        self.i_act = 0.0
        self.fault = False
        self.sag_fraction = 1.0
        self.out = Sample()
        self.out.u_pot, self.out.u_lc_dt, self.out.u_lc_grf = u_pot, u_lc_dt, u_lc_grf
        self.out.acc_z = int(round(accel_counts_per_g))  # at rest: +1 g on the z axis
        self._decay_dt = -1.0
        self._alpha = 0.0

    @classmethod
    def from_config(cls, cfg, **sensors) -> "FirstOrderDrive":
        m = cfg.calibration.current_monitor
        return cls(cfg.sim.escon.tau_i, m.a_per_v, m.u_offset, m.u_min, m.u_max,
                   32768 / cfg.calibration.imu.accel_range_g, **sensors)

    def step(self, i_set: float, enable: bool, dt: float) -> Sample:
        if dt != self._decay_dt:
            self._decay_dt = dt
            self._alpha = 1.0 - pow(2.718281828459045, -dt / self.tau_i)
        target = i_set * self.sag_fraction if (enable and not self.fault) else 0.0
        self.i_act += (target - self.i_act) * self._alpha
        o = self.out
        o.u_imon = escon.monitor_voltage(self.i_act, self.a_per_v, self.u_offset, self.u_min, self.u_max)
        o.ready = not self.fault
        return o


class LockstepBackendModel:
    """Adapts any lock-step `hal.Backend` (the plant simulator) to the device-model interface.

    Each `step` writes one command (which advances the plant one control tick of its own
    rate, so `dt` must equal it) and returns the plant's newest raw sample.
    """

    def __init__(self, backend):
        self.backend = backend
        self.cmd = Command()

    def step(self, i_set: float, enable: bool, dt: float):
        c = self.cmd
        c.seq += 1
        c.i_set = i_set
        c.enable = enable
        self.backend.write(c)
        return self.backend.read()


# --------------------------------------------------------------------------- the emulator
class DaqBridgeEmulator:
    """The DAQ bridge on a pty; see the module docstring."""

    def __init__(self, model, *, rate_hz: float, escon_map: escon.SetpointMap | None = None,
                 escon_analog: bool = True, analog_v_min: float = -10.0, analog_v_max: float = 10.0,
                 analog_bits: int = 12, channels: int = 0, protocol_version: int = P.PROTOCOL_VERSION,
                 firmware: int = 0x454D5531, seed: int = 0, clock=time.monotonic):
        self.model = model
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.escon_map = escon_map  # ESCON Studio's map; None = the one the host's HELLO sends
        self.escon_analog = escon_analog
        self.analog_v_min, self.analog_v_max, self.analog_bits = analog_v_min, analog_v_max, analog_bits
        self.channels = channels
        self.protocol_version = protocol_version
        self.firmware = firmware
        self.rng = random.Random(seed)
        self._clock = clock
        self.master = -1
        self._slave = -1
        self.port = ""
        self._dec = P.FrameDecoder(self._on_frame)
        self._inq = array.array("i", [0])  # TIOCINQ result
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._unplug_req = False
        self.unplugged = threading.Event()
        self.watchdog_tripped = threading.Event()
        # device state
        self.configured = False
        self.hello = None
        self.bridge_map: escon.SetpointMap | None = None
        self.wd_timeout = 0.0
        self.seq = 0  # next sample sequence number
        self.k = 0  # device ticks (manual mode: device time = k dt)
        self.enabled = False  # the enable line
        self.i_cmd = 0.0  # [A] commanded by the host, clamped
        self.i_escon = 0.0  # [A] set value as the ESCON reads it
        self.setpoint = 0.0  # [V] or duty driven by the bridge
        self.i_driven_ma = 0
        self.wd_latched = False
        self.last_cmd_seq = -1
        self.last_cmd_t = 0.0
        self.t_unplugged = None  # host-monotonic time of the unplug
        self.trips: list[tuple[float, float]] = []  # (device time of the trip, time since the last command)
        # counters
        self.frames_sent = 0
        self.rx_frames = 0
        self.rx_bad_values = 0
        self.tx_overflow = 0
        self.tx_partial = 0
        self.last_tx = 0  # bytes written in the last period
        self.resyncs = 0
        self.expected = {"corrupt": 0, "missing": 0}  # what the host must count for the injected faults
        self.injected = collections.Counter()
        self._inj: collections.deque = collections.deque()
        self._held: list[bytes] = []
        self._hold_left = 0
        self._concat: bytes | None = None
        self._loss = 0.0
        self._loss_acc = 0.0
        self._tx: list[bytes] = []
        self._now = 0.0

    @classmethod
    def from_config(cls, cfg, model=None, **kw) -> "DaqBridgeEmulator":
        """The bridge and ESCON as the configuration describes them; default model `FirstOrderDrive`."""
        s = cfg.hal.serial
        analog = s.setpoint == "analog"
        m = (escon.analog_map(s.setpoint_i_max, s.analog_v_at_minus_imax, s.analog_v_at_plus_imax) if analog
             else escon.pwm_map(s.setpoint_i_max, s.pwm_duty_at_minus_imax, s.pwm_duty_at_plus_imax))
        kw.setdefault("seed", cfg.sim.seed)
        kw.setdefault("escon_map", m)
        return cls(model if model is not None else FirstOrderDrive.from_config(cfg), rate_hz=cfg.loop.rate_hz,
                   escon_analog=analog, analog_v_min=s.analog_v_min, analog_v_max=s.analog_v_max,
                   analog_bits=s.analog_bits, **kw)

    # ------------------------------------------------------------------ lifecycle
    def open(self) -> str:
        """Create the pty; returns the port path the host opens."""
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no newline translation before the host configures it
        os.set_blocking(self.master, False)
        self.port = os.ttyname(self._slave)
        return self.port

    def start(self) -> "DaqBridgeEmulator":
        """Run at `rate_hz` on wall-clock time in a daemon thread."""
        if self.master < 0:
            self.open()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="daq-bridge-emulator", daemon=True)
        self._thread.start()
        return self

    def pause(self) -> None:
        """Stop the thread (the device stops sampling) but keep the pty; then read what the host sent."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        self._receive()

    def stop(self) -> None:
        """Stop the thread and close the pty. Safe to call twice."""
        self.pause()
        for fd in (self.master, self._slave):
            if fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self.master = self._slave = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()

    def unplug(self, timeout: float = 2.0) -> float:
        """Close the pty's master side (as pulling the cable); returns the monotonic time it happened."""
        if self._thread is None:
            self._close_master()
        else:
            self._unplug_req = True  # the device thread closes it between two of its writes
            if not self.unplugged.wait(timeout):
                raise TimeoutError("emulator thread did not unplug")
        return self.t_unplugged

    def _close_master(self) -> None:
        fd, self.master = self.master, -1
        if fd >= 0:
            os.close(fd)
        self.t_unplugged = time.monotonic()
        self.unplugged.set()

    # ------------------------------------------------------------------ fault injection
    def inject(self, kind: str, count: int = 1, size: int = 64) -> None:
        """Queue `count` faults of `kind` for the next sample frames (thread-safe). `size`: garbage burst bytes."""
        if kind not in ("bitflip", "truncate", "concat", "garbage", "silence", "hold"):
            raise ValueError(f"unknown fault kind {kind!r}")
        self._inj.append((kind, count, size))

    def set_loss(self, fraction: float) -> None:
        """Drop exactly `fraction` of the sample frames from now on (error diffusion, not random)."""
        self._loss = fraction
        self._loss_acc = 0.0

    @property
    def pending(self) -> bool:
        """Injections not yet applied (or a held frame not yet sent)."""
        return bool(self._inj) or self._concat is not None or bool(self._held)

    # ------------------------------------------------------------------ one period
    def _run(self) -> None:
        clock = self._clock
        t0 = next_t = clock()
        catchup_max = 50 * self.dt
        while not self._stop.is_set():
            now = clock()
            if now < next_t:
                time.sleep(next_t - now)
                continue
            if now - next_t > catchup_max:  # stalled: resync, device time jumps, no sequence gap
                next_t = now
                self.resyncs += 1
            self._tick(next_t - t0, now)
            next_t += self.dt

    def tick(self) -> None:
        """Manual mode: advance one period on device time."""
        t = self.k * self.dt
        self._tick(t, t)

    def _tick(self, t_dev: float, now: float) -> None:
        self.k += 1
        self._now = now
        if self._unplug_req and self.master >= 0:
            self._close_master()
        self._receive()
        # device-side watchdog (architecture: safety layer 4)
        if self.enabled and now - self.last_cmd_t > self.wd_timeout:
            self.trips.append((t_dev, now - self.last_cmd_t))
            self.enabled = False
            self.wd_latched = True
            self.watchdog_tripped.set()
        self._apply()
        raw = self.model.step(self.i_escon, self.enabled, self.dt)
        if self.configured:
            flags = P.FLAG_CONFIGURED | (P.FLAG_READY if raw.ready else 0)
            flags |= (P.FLAG_ENABLED if self.enabled else 0) | (P.FLAG_WATCHDOG if self.wd_latched else 0)
            payload = P.SAMPLE.pack(
                P.T_SAMPLE, self.seq & _U32, int(t_dev * 1e6) & _U32,
                _i32(raw.u_pot * 1e6), _i32(raw.u_lc_dt * 1e6), _i32(raw.u_lc_grf * 1e6), _i32(raw.u_imon * 1e6),
                _i32(raw.u_pot_c2 * 1e6), _i16(raw.acc_x), _i16(raw.acc_y), _i16(raw.acc_z),
                _i16(raw.gyr_x), _i16(raw.gyr_y), _i16(raw.gyr_z), _i32(raw.enc_m), flags,
                max(self.last_cmd_seq, 0) & _U32, self.i_driven_ma, (self._dec.corrupt + self.rx_bad_values) & 0xFFFF,
            )
            self.seq += 1
            self._send_sample(P.frame(payload))
        self._flush()

    def _apply(self) -> None:
        """The set-value path: host mA -> bridge map -> (12-bit ESCON input) -> ESCON Studio map -> A."""
        if not self.enabled or self.bridge_map is None:
            self.i_escon = 0.0
            self.i_driven_ma = 0
            self.setpoint = self.bridge_map.setpoint(0.0) if self.bridge_map else 0.0
            return
        s = self.bridge_map.setpoint(self.i_cmd)
        if self.escon_analog:
            s = escon.quantize(s, self.analog_v_min, self.analog_v_max, self.analog_bits)
        self.setpoint = s
        m = self.escon_map if self.escon_map is not None else self.bridge_map
        self.i_escon = m.current(s)
        bm = self.bridge_map
        self.i_driven_ma = int(round(max(-bm.i_max, min(bm.i_max, self.i_cmd)) * 1000))

    # ------------------------------------------------------------------ input
    def _receive(self) -> None:
        if self.master < 0:
            return
        inq = self._inq
        while True:
            try:
                # only read what is there: an empty read waits for the tty's flip-buffer worker
                fcntl.ioctl(self.master, termios.TIOCINQ, inq, True)
                if not inq[0]:
                    return
                data = os.read(self.master, 4096)
            except BlockingIOError:
                return
            except OSError:
                return  # host side not open (EIO): nothing to read
            if not data:
                return
            self._dec.feed(data, len(data))

    def _on_frame(self, buf, n: int) -> None:
        t = buf[0]
        if t == P.T_HELLO:
            h = P.HELLO.unpack_from(buf, 0)
            self.hello = h
            _, ver, rate, sp, i_max_ma, v_m, v_p, d_m, d_p, pwm_hz, wd_us = h
            result = P.ACK_OK
            if ver != self.protocol_version:
                result = P.ACK_BAD_VERSION
            else:
                try:
                    i_max = i_max_ma * 1e-3
                    self.bridge_map = (escon.analog_map(i_max, v_m * 1e-3, v_p * 1e-3) if sp == P.SETPOINT_ANALOG
                                       else escon.pwm_map(i_max, d_m / P.DUTY_SCALE, d_p / P.DUTY_SCALE))
                except ValueError:
                    result = P.ACK_BAD_CONFIG
            self.enabled = False
            self.wd_latched = False
            self.configured = result == P.ACK_OK
            self.wd_timeout = wd_us * 1e-6
            self.seq = 0
            self.last_cmd_seq = -1
            self._tx.append(P.frame(P.HELLO_ACK.pack(
                P.T_HELLO_ACK, self.protocol_version, result, int(self.rate_hz), self.channels, self.firmware)))
        elif t == P.T_COMMAND:
            _, seq, i_ma, en, wd_us = P.COMMAND.unpack_from(buf, 0)
            if not self.configured or en > 1:
                self.rx_bad_values += 1
                return
            self.rx_frames += 1
            if seq == self.last_cmd_seq:
                return  # a repeated command does not feed the watchdog
            self.last_cmd_seq = seq
            self.last_cmd_t = self._now
            if wd_us:
                self.wd_timeout = wd_us * 1e-6
            if not en:
                self.wd_latched = False  # re-armed
            self.enabled = bool(en) and not self.wd_latched
            self.i_cmd = i_ma * 1e-3
        else:
            self.rx_bad_values += 1

    # ------------------------------------------------------------------ output with faults
    def _send_sample(self, wire: bytes) -> None:
        self.frames_sent += 1
        exp = self.expected
        if self._concat is not None:  # second half of a concatenation
            self._tx.append(self._concat + wire[1:])
            self._concat = None
            return
        if self._loss > 0:
            self._loss_acc += self._loss
            if self._loss_acc >= 1.0:
                self._loss_acc -= 1.0
                self.injected["loss"] += 1
                exp["missing"] += 1
                return
        if self._hold_left:
            self._held.append(wire)
            self._hold_left -= 1
            if not self._hold_left:
                self._tx.append(b"".join(self._held))
                self._held.clear()
            return
        if not self._inj:
            self._tx.append(wire)
            return
        kind, count, size = self._inj[0]
        if kind == "hold":  # withhold `count` frames, then send them in one write
            self._inj.popleft()
            self.injected[kind] += count
            self._held.append(wire)
            self._hold_left = count - 1
            if not self._hold_left:
                self._tx.append(b"".join(self._held))
                self._held.clear()
            return
        if count <= 1:
            self._inj.popleft()
        else:
            self._inj[0] = (kind, count - 1, size)
        self.injected[kind] += 1
        rng = self.rng
        if kind == "bitflip":
            b = bytearray(wire)
            while True:  # a 0 -> 1 flip inside the stuffed bytes: never makes a delimiter
                i = rng.randrange(1, len(b) - 1)
                bit = rng.randrange(8)
                if not b[i] >> bit & 1:
                    break
            b[i] |= 1 << bit
            self._tx.append(bytes(b))
            exp["corrupt"] += 1
            exp["missing"] += 1
        elif kind == "truncate":
            cut = rng.randrange(2, len(wire) - 1)  # keep the leading delimiter and at least one byte
            self._tx.append(wire[:cut])  # the next frame's leading delimiter ends the fragment
            exp["corrupt"] += 1
            exp["missing"] += 1
        elif kind == "concat":
            self._concat = wire[:-1]  # its trailing delimiter lost; the next frame's leading one too
            exp["corrupt"] += 1
            exp["missing"] += 2
        elif kind == "garbage":
            self._tx.append(wire)
            burst = bytes(rng.randrange(256) for _ in range(rng.randrange(1, size + 1)))
            self._tx.append(burst)
            exp["corrupt"] += sum(1 for part in burst.split(b"\x00") if part)
        elif kind == "silence":
            exp["missing"] += 1

    def _flush(self) -> None:
        self.last_tx = 0
        if not self._tx:
            return
        data = b"".join(self._tx)
        self._tx.clear()
        if self.master < 0:
            return
        try:
            self.last_tx = os.write(self.master, data)
            if self.last_tx < len(data):
                self.tx_partial += 1  # the rest is lost: the host sees one cut frame
        except BlockingIOError:
            self.tx_overflow += 1  # the host is not reading: the frames are lost, as on a full USB FIFO
        except OSError:
            pass
