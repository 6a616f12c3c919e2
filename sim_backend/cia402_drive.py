"""A simulated EPOS4-like CANopen drive (CiA 301 + CiA 402, CST mode) on a python-can bus, for tests without hardware.

What it implements, as the EPOS4 does: NMT (boot-up, pre-operational / operational), an
expedited SDO server over its object dictionary, RPDO1/TPDO1 with the mapping the master
writes (0x1600 / 0x1A00, synchronous: the RPDO acts and the TPDO is sent on each SYNC), the
CiA 402 power state machine driven by 0x6040 and reported in 0x6041, Cyclic Synchronous
Torque (0x6060 = 10; target torque 0x6071 in per mille of the rated torque 0x6076, clamped to
0x6072), a heartbeat producer (0x1017) and a heartbeat consumer (0x1016) whose loss raises EMCY
0x8130 and performs the 0x6007 abort-connection option (3 = quick stop), and EMCY on faults.

The motor behind it is a first-order current loop (time constant `tau_i`) driving the rotor
inertia with viscous damping: J dw/dt = tau - d_m w; 0x6064 counts `increments_per_rev` per
turn. Fault injection: `inject_fault(code)` and `inject_bus_error()` (a socketcan-style
bus-off error frame). Run in a thread (`start()`/`stop()`) or as a process (`main`).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

import can

from hal import cia402 as co
from hal.can_loopback import CAN_ERR_BUSOFF, LoopbackBus

# object dictionary entry: [value, size in bytes, signed, writable]
_RO, _RW = False, True


class Cia402Drive:
    """One simulated drive node; `poll()` handles what arrived and runs its timers (or `start()` a thread that does)."""

    def __init__(self, bus: can.BusABC, *, node_id: int, rated_torque: float, theta_m: float, d_m: float,
                 tau_i: float, increments_per_rev: int) -> None:
        self.bus = bus
        self.node_id = node_id
        self.theta_m = theta_m  # [kg m^2] rotor (+ reflected) inertia
        self.d_m = d_m  # [N m s/rad] viscous damping
        self.tau_i = tau_i  # [s] current-loop lag
        self.increments_per_rev = increments_per_rev
        self.od: dict[tuple[int, int], list] = {}
        self._build_od(rated_torque)
        self.nmt = co.HB_PRE_OPERATIONAL
        self.state = co.SWITCH_ON_DISABLED  # not-ready-to-switch-on passes by itself after boot
        self.torque_actual = 0.0  # [per mille]
        self.omega = 0.0  # [rad/s]
        self.angle = 0.0  # [rad]
        self.fault_code = 0
        self.fault_persistent = False
        self.syncs = 0
        self.quick_stops = 0
        self.heartbeat_losses = 0
        self.emcy_sent: list[int] = []
        self.applied_target = 0  # [per mille] the target torque acted on at the last SYNC
        self._rpdo_pending: bytes | None = None
        self._last_cw = 0
        self._hb_last_rx: float | None = None  # consumer armed once the first heartbeat arrived
        self._hb_next_tx = 0.0
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.lock = threading.Lock()  # held while a message is handled: tests read a consistent state
        self._sync_statusword()

    # ------------------------------------------------------------------ object dictionary
    def _build_od(self, rated_torque: float) -> None:
        def add(index, sub, value, size, signed=False, writable=_RW):
            self.od[(index, sub)] = [value, size, signed, writable]

        n = self.node_id
        add(co.OD_DEVICE_TYPE, 0, 0x00020192, 4, writable=_RO)  # CiA 402 servo drive
        add(co.OD_ERROR_REGISTER, 0, 0, 1, writable=_RO)
        add(co.OD_CYCLE_PERIOD, 0, 1000, 4)
        add(co.OD_HB_CONSUMER, 0, 1, 1, writable=_RO)
        add(co.OD_HB_CONSUMER, 1, 0, 4)
        add(co.OD_HB_PRODUCER, 0, 0, 2)
        add(co.OD_RPDO1_COMM, 0, 2, 1, writable=_RO)
        add(co.OD_RPDO1_COMM, 1, co.COB_RPDO1 + n, 4)
        add(co.OD_RPDO1_COMM, 2, 255, 1)
        add(co.OD_TPDO1_COMM, 0, 2, 1, writable=_RO)
        add(co.OD_TPDO1_COMM, 1, co.COB_TPDO1 + n, 4)
        add(co.OD_TPDO1_COMM, 2, 255, 1)
        for base, count in ((co.OD_RPDO1_MAP, 8), (co.OD_TPDO1_MAP, 8)):
            add(base, 0, 0, 1)
            for sub in range(1, count + 1):
                add(base, sub, 0, 4)
        add(co.OD_ABORT_CONNECTION, 0, co.ABORT_ACTION_FAULT, 2, signed=True)
        add(co.OD_ERROR_CODE, 0, 0, 2, writable=_RO)
        add(co.OD_CONTROLWORD, 0, 0, 2)
        add(co.OD_STATUSWORD, 0, 0, 2, writable=_RO)
        add(co.OD_QUICK_STOP_OPTION, 0, 6, 2, signed=True)  # 6: stay in quick stop active
        add(co.OD_MODES_OF_OPERATION, 0, 0, 1, signed=True)
        add(co.OD_MODES_DISPLAY, 0, 0, 1, signed=True, writable=_RO)
        add(co.OD_POSITION_ACTUAL, 0, 0, 4, signed=True, writable=_RO)
        add(co.OD_TARGET_TORQUE, 0, 0, 2, signed=True)
        add(co.OD_MAX_TORQUE, 0, 1000, 2)
        add(co.OD_RATED_TORQUE, 0, round(rated_torque * 1e6), 4)  # [uN m]
        add(co.OD_TORQUE_ACTUAL, 0, 0, 2, signed=True, writable=_RO)

    def get(self, index: int, sub: int = 0) -> int:
        return self.od[(index, sub)][0]

    def _sync_statusword(self) -> None:
        self.od[(co.OD_STATUSWORD, 0)][0] = co.statusword_of(self.state)
        self.od[(co.OD_ERROR_CODE, 0)][0] = self.fault_code
        self.od[(co.OD_ERROR_REGISTER, 0)][0] = 1 if self.state in (co.FAULT, co.FAULT_REACTION_ACTIVE) else 0

    # ------------------------------------------------------------------ running
    def start(self) -> "Cia402Drive":
        self._stop.clear()
        self._send(co.COB_HEARTBEAT + self.node_id, bytes([co.HB_BOOTUP]))
        self._thread = threading.Thread(target=self._run, name=f"cia402-drive-{self.node_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.is_set():
            self.poll(0.001)

    def poll(self, timeout: float = 0.0) -> None:
        """Handle every frame that arrives within `timeout`, then run the heartbeat timers."""
        msg = self.bus.recv(timeout)
        while msg is not None:
            with self.lock:
                self.handle(msg, time.monotonic())
            msg = self.bus.recv(0.0)
        with self.lock:
            self.timers(time.monotonic())

    def timers(self, now: float) -> None:
        period = self.get(co.OD_HB_PRODUCER) * 1e-3
        if period > 0 and now >= self._hb_next_tx:
            self._hb_next_tx = now + period
            self._send(co.COB_HEARTBEAT + self.node_id, bytes([self.nmt]))
        entry = self.get(co.OD_HB_CONSUMER, 1)
        consumer_time = (entry & 0xFFFF) * 1e-3
        if consumer_time > 0 and self._hb_last_rx is not None and now - self._hb_last_rx > consumer_time:
            self._hb_last_rx = None  # disarmed until the master's heartbeat comes back
            self.heartbeat_losses += 1
            self._emcy(co.EMCY_HEARTBEAT)
            self._abort_connection()

    def _abort_connection(self) -> None:
        """Perform the 0x6007 abort-connection option after a heartbeat loss (CiA 402 6.3.1)."""
        action = self.get(co.OD_ABORT_CONNECTION)
        if action == co.ABORT_ACTION_FAULT:
            self._enter_fault(co.EMCY_HEARTBEAT, emcy=False)
        elif action == co.ABORT_ACTION_DISABLE_VOLTAGE:
            self._command(co.CW_DISABLE_VOLTAGE)
        elif action == co.ABORT_ACTION_QUICK_STOP:
            self._command(co.CW_QUICK_STOP)

    # ------------------------------------------------------------------ frames
    def handle(self, msg: can.Message, now: float) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        cob = msg.arbitration_id
        n = self.node_id
        if cob == co.COB_NMT and len(msg.data) >= 2 and msg.data[1] in (0, n):
            self._nmt(msg.data[0])
        elif cob == co.COB_SDO_RX + n:
            self._sdo(bytes(msg.data).ljust(8, b"\0"))
        elif cob == co.COB_SYNC:
            self._on_sync()
        elif cob == self.get(co.OD_RPDO1_COMM, 1) and self.nmt == co.HB_OPERATIONAL:
            self._rpdo_pending = bytes(msg.data)
            if self.get(co.OD_RPDO1_COMM, 2) > 240:  # asynchronous RPDO acts at once
                self._apply_rpdo()
        elif cob & 0x780 == co.COB_HEARTBEAT and cob != co.COB_HEARTBEAT + n:
            entry = self.get(co.OD_HB_CONSUMER, 1)
            if entry & 0xFFFF and (entry >> 16) & 0x7F == cob - co.COB_HEARTBEAT:
                self._hb_last_rx = now

    def _send(self, cob: int, data: bytes) -> None:
        try:
            self.bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
        except can.CanError:
            pass  # a real node loses the frame too

    def _nmt(self, command: int) -> None:
        if command == co.NMT_START:
            self.nmt = co.HB_OPERATIONAL
        elif command == co.NMT_STOP:
            self.nmt = co.HB_STOPPED
        elif command == co.NMT_PRE_OPERATIONAL:
            self.nmt = co.HB_PRE_OPERATIONAL
        elif command in (co.NMT_RESET_NODE, co.NMT_RESET_COMMUNICATION):
            self.nmt = co.HB_PRE_OPERATIONAL
            self._hb_last_rx = None
            self._send(co.COB_HEARTBEAT + self.node_id, bytes([co.HB_BOOTUP]))

    def _emcy(self, code: int) -> None:
        self.emcy_sent.append(code)
        self._send(co.COB_EMCY + self.node_id, co.EMCY.pack(code, self.get(co.OD_ERROR_REGISTER), b"\0" * 5))

    # ------------------------------------------------------------------ SDO server (expedited)
    def _sdo(self, data: bytes) -> None:
        command, index, sub, value = co.SDO.unpack(data)
        reply = co.COB_SDO_TX + self.node_id
        key = (index, sub)
        entry = self.od.get(key)
        abort = 0
        if entry is None:
            abort = co.SDO_ABORT_NO_SUBINDEX if any(k[0] == index for k in self.od) else co.SDO_ABORT_NO_OBJECT
        elif command == co.SDO_UPLOAD_REQUEST:
            raw = entry[0] & ((1 << (8 * entry[1])) - 1)
            self._send(reply, co.SDO.pack(0x43 | ((4 - entry[1]) << 2), index, sub, raw))
            return
        elif command & 0xE0 == 0x20 and command & 0x02:  # expedited download
            if not entry[3]:
                abort = co.SDO_ABORT_READ_ONLY
            else:
                size = co.sdo_expedited_size(command)
                value &= (1 << (8 * size)) - 1
                if entry[2] and value >= 1 << (8 * entry[1] - 1):
                    value -= 1 << (8 * entry[1])
                abort = self._write(key, value)
                if not abort:
                    self._send(reply, co.SDO.pack(co.SDO_DOWNLOAD_RESPONSE, index, sub, 0))
                    return
        else:
            abort = co.SDO_ABORT_COMMAND
        self._send(reply, co.SDO.pack(co.SDO_ABORT, index, sub, abort))

    def _write(self, key: tuple[int, int], value: int) -> int:
        """Store an SDO-written value; return an abort code (0 = accepted)."""
        index, sub = key
        if index == co.OD_MODES_OF_OPERATION and value != co.MODE_CST:
            return co.SDO_ABORT_RANGE  # this simulation only does CST
        if index in (co.OD_RPDO1_MAP, co.OD_TPDO1_MAP, co.OD_RPDO1_COMM, co.OD_TPDO1_COMM) and \
                self.nmt == co.HB_OPERATIONAL:
            return co.SDO_ABORT_STATE  # PDOs are configured in pre-operational only
        if index in (co.OD_RPDO1_MAP, co.OD_TPDO1_MAP) and sub > 0:
            if (value >> 16, (value >> 8) & 0xFF) not in self.od:
                return co.SDO_ABORT_RANGE
        self.od[key][0] = value
        if index == co.OD_MODES_OF_OPERATION:
            self.od[(co.OD_MODES_DISPLAY, 0)][0] = value
        elif index == co.OD_CONTROLWORD:
            self._command(value)
        elif index == co.OD_HB_CONSUMER:
            self._hb_last_rx = None
        return 0

    # ------------------------------------------------------------------ PDOs and the cycle
    def _mapped(self, base: int) -> list[tuple[tuple[int, int], int]]:
        out = []
        for sub in range(1, self.get(base) + 1):
            entry = self.get(base, sub)
            out.append(((entry >> 16, (entry >> 8) & 0xFF), (entry & 0xFF) // 8))
        return out

    def _apply_rpdo(self) -> None:
        data, self._rpdo_pending = self._rpdo_pending, None
        offset = 0
        for key, size in self._mapped(co.OD_RPDO1_MAP):
            if offset + size > len(data):
                return  # too short: a real drive raises a PDO length error; here it is ignored
            value = int.from_bytes(data[offset:offset + size], "little", signed=self.od[key][2])
            offset += size
            self.od[key][0] = value
            if key[0] == co.OD_CONTROLWORD:
                self._command(value)

    def _on_sync(self) -> None:
        self.syncs += 1
        if self._rpdo_pending is not None:
            self._apply_rpdo()
        self._step(self.get(co.OD_CYCLE_PERIOD) * 1e-6)
        if self.nmt == co.HB_OPERATIONAL and not self.get(co.OD_TPDO1_COMM, 1) & co.PDO_COB_DISABLED \
                and self.get(co.OD_TPDO1_COMM, 2) <= 240:
            out = bytearray()
            for key, size in self._mapped(co.OD_TPDO1_MAP):
                entry = self.od[key]
                out += (entry[0] & ((1 << (8 * size)) - 1)).to_bytes(size, "little")
            self._send(self.get(co.OD_TPDO1_COMM, 1) & 0x7FF, bytes(out))

    def _step(self, dt: float) -> None:
        """Advance the current loop and the rotor by one cycle (J dw/dt = tau - d_m w)."""
        if self.state == co.OPERATION_ENABLED and self.get(co.OD_MODES_DISPLAY) == co.MODE_CST:
            limit = self.get(co.OD_MAX_TORQUE)
            target = max(-limit, min(limit, self.get(co.OD_TARGET_TORQUE)))
        else:
            target = 0  # quick stop, disabled and fault: no torque
        self.applied_target = target
        if self.tau_i > 0 and self.state == co.OPERATION_ENABLED:
            self.torque_actual += (target - self.torque_actual) * (1.0 - math.exp(-dt / self.tau_i))
        else:
            self.torque_actual = float(target)
        tau = self.torque_actual * 1e-3 * self.get(co.OD_RATED_TORQUE) * 1e-6  # [N m]
        if self.theta_m > 0:
            self.omega += (tau - self.d_m * self.omega) / self.theta_m * dt
        self.angle += self.omega * dt
        self.od[(co.OD_TORQUE_ACTUAL, 0)][0] = round(self.torque_actual)
        counts = round(self.angle / (2 * math.pi) * self.increments_per_rev)
        self.od[(co.OD_POSITION_ACTUAL, 0)][0] = (counts + (1 << 31)) % (1 << 32) - (1 << 31)

    # ------------------------------------------------------------------ CiA 402 state machine
    def _command(self, cw: int) -> None:
        """Apply a controlword to the power state machine (CiA 402 transitions 2-16)."""
        rising_reset = cw & co.CW_FAULT_RESET and not self._last_cw & co.CW_FAULT_RESET
        self._last_cw = cw
        s = self.state
        if s in (co.FAULT, co.FAULT_REACTION_ACTIVE):
            if rising_reset and s == co.FAULT and not self.fault_persistent:
                self.fault_code = 0
                self.state = co.SWITCH_ON_DISABLED  # transition 15
                self._sync_statusword()
                self._emcy(co.EMCY_NO_ERROR)
            return
        if not cw & 0x02:  # disable voltage: transitions 7, 9, 10, 12
            self.state = co.SWITCH_ON_DISABLED
        elif cw & 0x06 == 0x02:  # quick stop: 7, 10, 11
            if s == co.OPERATION_ENABLED:
                self.state = co.QUICK_STOP_ACTIVE
                self.quick_stops += 1
                if self.get(co.OD_QUICK_STOP_OPTION) in (1, 2, 3, 4):
                    self.state = co.SWITCH_ON_DISABLED  # quick stop, then disable (options 1-4)
            elif s in (co.READY_TO_SWITCH_ON, co.SWITCHED_ON):
                self.state = co.SWITCH_ON_DISABLED
        elif cw & 0x0F == 0x06:  # shutdown: 2, 6, 8
            if s in (co.SWITCH_ON_DISABLED, co.SWITCHED_ON, co.OPERATION_ENABLED):
                self.state = co.READY_TO_SWITCH_ON
        elif cw & 0x0F == 0x07:  # switch on / disable operation: 3, 5
            if s in (co.READY_TO_SWITCH_ON, co.OPERATION_ENABLED):
                self.state = co.SWITCHED_ON
        elif cw & 0x0F == 0x0F:  # enable operation: 4, 16 (from ready to switch on: 3 first)
            if s == co.READY_TO_SWITCH_ON:
                self.state = co.SWITCHED_ON
            elif s in (co.SWITCHED_ON, co.QUICK_STOP_ACTIVE):
                self.state = co.OPERATION_ENABLED
        if s == co.OPERATION_ENABLED and self.state != co.OPERATION_ENABLED:
            self._output_off()
        self._sync_statusword()

    def _output_off(self) -> None:
        """The current loop runs on its own clock, not on SYNC: leaving operation enabled drops the torque at once."""
        self.torque_actual = 0.0
        self.applied_target = 0
        self.od[(co.OD_TORQUE_ACTUAL, 0)][0] = 0

    def _enter_fault(self, code: int, emcy: bool = True) -> None:
        self.fault_code = code
        self.state = co.FAULT
        self._output_off()
        self._sync_statusword()
        if emcy:
            self._emcy(code)
        else:
            self.emcy_sent.append(code)

    # ------------------------------------------------------------------ fault injection
    def inject_fault(self, code: int = co.EMCY_OVERCURRENT, persistent: bool = False) -> None:
        """The drive detects a fault: output off, FAULT state, EMCY with `code`."""
        with self.lock:
            self.fault_persistent = persistent
            self._enter_fault(code)

    def clear_fault(self) -> None:
        with self.lock:
            self.fault_persistent = False

    def inject_bus_error(self) -> None:
        """Put a socketcan-style bus-off error frame on the bus (what the master's controller would report)."""
        self.bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False,
                                  dlc=8, data=bytes(8)))


# --------------------------------------------------------------------------- as a process
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="simulated CiA 402 drive on the loopback CAN bus")
    p.add_argument("--channel", required=True, help="loopback bus GROUP:PORT")
    p.add_argument("--node-id", type=int, required=True)
    p.add_argument("--rated-torque", type=float, required=True, help="[N m]")
    p.add_argument("--theta-m", type=float, required=True, help="[kg m^2]")
    p.add_argument("--d-m", type=float, required=True, help="[N m s/rad]")
    p.add_argument("--tau-i", type=float, required=True, help="[s]")
    p.add_argument("--increments-per-rev", type=int, required=True)
    a = p.parse_args(argv)
    bus = LoopbackBus(a.channel)
    drive = Cia402Drive(bus, node_id=a.node_id, rated_torque=a.rated_torque, theta_m=a.theta_m, d_m=a.d_m,
                        tau_i=a.tau_i, increments_per_rev=a.increments_per_rev)
    drive._send(co.COB_HEARTBEAT + drive.node_id, bytes([co.HB_BOOTUP]))
    print("ready", flush=True)
    try:
        while True:
            drive.poll(0.01)
    except KeyboardInterrupt:
        return 0
    finally:
        bus.shutdown()


if __name__ == "__main__":
    sys.exit(main())
