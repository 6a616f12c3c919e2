"""Checking a configuration mapping against its structs: one message per problem, cross-field relations, host limits.

Each message names the key path, the value given and what is allowed. The number of messages
is capped (`MAX_PROBLEMS`; the rest are counted, not described), and the costly part of a
message (the did-you-mean for an unknown key) is only computed for the ones reported, so the
check stays linear in the size of the input however many problems it has.
"""

from __future__ import annotations

import difflib
import functools
import json
import math
import os
import re
from typing import Any

import msgspec.inspect as mi

from control.params import controller_problems
from hal import serial_protocol as P
from hopperd import timing
from sim_backend.devices import emulators

MAX_PROBLEMS = 50  # messages reported in full; the rest are counted ("... and N more")


class Problems:
    """The problems found so far: the first `limit` as messages, the rest only counted."""

    __slots__ = ("items", "total", "limit")

    def __init__(self, limit: int = MAX_PROBLEMS):
        self.items: list[str] = []
        self.total = 0
        self.limit = limit

    @property
    def full(self) -> bool:
        """True once no further message will be kept (callers then skip composing it)."""
        return len(self.items) >= self.limit

    def add(self, message: str) -> None:
        self.total += 1
        if not self.full:
            self.items.append(message)

    def count(self) -> None:
        """One more problem whose message is not composed (the list is full)."""
        self.total += 1

    def as_list(self) -> list[str]:
        more = self.total - len(self.items)
        return self.items + ([f"... and {more} more problem(s) not listed"] if more else [])

    def __bool__(self) -> bool:
        return self.total > 0


# --------------------------------------------------------------------------- formatting
def describe(value: Any) -> str:
    if isinstance(value, str):
        text = json.dumps(value)
        return text if len(text) <= 80 else text[:77] + '..."'
    if isinstance(value, (dict, list)):
        return f"a {type(value).__name__}"
    return repr(value) if not isinstance(value, bool) else str(value).lower()


def unwrap(t):
    """Strip Metadata wrappers; return (inner type info, description)."""
    desc = ""
    while isinstance(t, mi.Metadata):
        desc = (t.extra_json_schema or {}).get("description", desc)
        t = t.type
    return t, desc


def fmt(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


# --------------------------------------------------------------------------- per key
def _check_number(path: str, value: Any, t, unit: str) -> str | None:
    kind = "an integer" if isinstance(t, mi.IntType) else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{path}: {describe(value)} is not {kind}{unit}"
    if isinstance(t, mi.IntType) and not isinstance(value, int):
        return f"{path}: {describe(value)} is not {kind}{unit}"
    if isinstance(value, float) and not math.isfinite(value):
        return f"{path}: {describe(value)} is not a finite number{unit}"
    if t.ge is not None and value < t.ge:
        return f"{path}: {fmt(value)} is below the minimum {fmt(t.ge)}{unit}"
    if t.gt is not None and value <= t.gt:
        return f"{path}: {fmt(value)} must be greater than {fmt(t.gt)}{unit}"
    if t.le is not None and value > t.le:
        return f"{path}: {fmt(value)} is above the maximum {fmt(t.le)}{unit}"
    if t.lt is not None and value >= t.lt:
        return f"{path}: {fmt(value)} must be less than {fmt(t.lt)}{unit}"
    return None


def choices_of(t) -> tuple | None:
    """The allowed values a field's metadata names (`Meta(extra={"choices": callable})`), read now; None: any."""
    while isinstance(t, mi.Metadata):
        if t.extra and "choices" in t.extra:
            return tuple(t.extra["choices"]())
        t = t.type
    return None


def check_value(path: str, value: Any, t, desc: str, out: Problems, choices: tuple | None = None) -> None:
    m = re.match(r"\[([^\]]+)\]", desc)
    unit = f" [{m.group(1)}]" if m else ""
    if isinstance(t, mi.StructType):
        check_struct(path, value, t, out)
        return
    problem = None
    if isinstance(t, (mi.FloatType, mi.IntType)):
        problem = _check_number(path, value, t, unit)
    elif isinstance(t, mi.BoolType):
        problem = None if isinstance(value, bool) else f"{path}: {describe(value)} is not true or false"
    elif isinstance(t, mi.StrType):
        if not isinstance(value, str):
            problem = f"{path}: {describe(value)} is not a string"
        elif t.min_length and len(value) < t.min_length:
            problem = f"{path}: must not be empty"
        elif choices is not None and value not in choices:
            problem = f"{path}: {describe(value)} is not one of {', '.join(describe(v) for v in choices)}"
    elif isinstance(t, mi.LiteralType):
        if not (value in t.values and type(value) is type(t.values[0])):
            problem = f"{path}: {describe(value)} is not one of {', '.join(describe(v) for v in t.values)}"
    elif isinstance(t, mi.ListType):
        if not isinstance(value, list):
            problem = f"{path}: {describe(value)} is not a list"
        else:
            item, _ = unwrap(t.item_type)
            for i, v in enumerate(value):
                check_value(f"{path}[{i}]", v, item, desc, out)
    else:
        raise TypeError(f"config checker does not know type {t!r} at {path}")  # a programming error
    if problem is not None:
        out.add(problem)


# Keys that moved to another place: a file written for an older hopperd gets told where they went.
MOVED = {
    "loop.tare_time": "homing.tare_time",
    "loop.slack_current": "homing.slack_current",
    "loop.slack_force": "homing.slack_force",
    "loop.homing_timeout": "homing.timeout",
    "loop.stop_ramp": "stopping.ramp",
    "loop.lower_current": "stopping.lower_current",
    "loop.rest_height": "stopping.rest_height",
    "loop.rest_speed": "stopping.rest_speed",
    "loop.stop_timeout": "stopping.timeout",
}

# Keys that are gone, with what replaced them: a file written for an older hopperd is told to delete them
# (`without_removed` drops them from a recorded configuration, which cannot be edited).
REMOVED = {
    "calibration.load_cell_dt.linear_min_kg": "the calibration finds the non-linear low range in the data "
    "(hopperd calibrate load-cell)",
    "calibration.load_cell_grf.linear_min_kg": "the calibration finds the non-linear low range in the data "
    "(hopperd calibrate load-cell --cell grf)",
    # (3.4)/(3.8) were read as printed, a slope -(k_num/k_den) k_scale through zero; they are the weights' fit
    # turned round, with its zero in u_zero (control.calibration): a fitted k_num is not a u_zero, so it is not moved
    "calibration.load_cell_dt.k_num": "(3.4) is read as the calibration fit it is: the zero is u_zero (the "
    "thesis' 0.0332223 V), the slope k_den / k_scale [V/g]; run hopperd calibrate load-cell again",
    "calibration.load_cell_grf.k_num": "(3.8) is read as the calibration fit it is: the zero is u_zero (the "
    "thesis' 0.0215042 V), the slope k_den / k_scale [V/g]; run hopperd calibrate load-cell --cell grf again",
    "calibration.load_cell_dt.amp_sign": "the amplifier does not invert: (3.4) read as its fit rises with the load",
    "calibration.load_cell_grf.amp_sign": "the amplifier does not invert: (3.8) read as its fit rises with the load",
}


def without_removed(data: dict) -> dict:
    """`data` without the REMOVED keys; the mappings on the way to one are copied, `data` itself is not changed."""
    for dotted in REMOVED:
        *parents, last = dotted.split(".")
        node: Any = data
        for part in parents:
            node = node.get(part) if isinstance(node, dict) else None
        if isinstance(node, dict) and last in node:
            data = node = dict(data)
            for part in parents:
                node[part] = dict(node[part])
                node = node[part]
            del node[last]
    return data


@functools.cache
def struct_info(cls: type) -> mi.StructType:
    """msgspec's description of a config struct class (its fields, their types and constraints). Cached: a
    class does not change, and building it evaluates every annotation (34 ms for Config: once per sweep cell)."""
    t = mi.type_info(cls)
    if not isinstance(t, mi.StructType):
        raise TypeError(f"{cls.__name__} is not a msgspec Struct")
    return t


def check_struct(path: str, data: Any, t: mi.StructType, out: Problems) -> None:
    """Every key of `data` against the struct `t`: unknown keys (with a did-you-mean), missing ones, values."""
    if not isinstance(data, dict):
        out.add(f"{path or 'the top level'}: {describe(data)} is not a mapping")
        return
    names = [f.name for f in t.fields]
    known = set(names)
    for key in data:
        if key in known:
            continue
        if out.full:  # counted only: the did-you-mean below is the costly part
            out.count()
            continue
        dotted = f"{path}.{key}" if path else str(key)
        name = f"{path + '.' if path else ''}{describe(key) if not isinstance(key, str) else key[:100]}"
        if dotted in REMOVED:
            out.add(f"{name}: removed key: {REMOVED[dotted]}; delete it from the file")
            continue
        moved = MOVED.get(dotted)
        close = difflib.get_close_matches(str(key)[:100], names, n=1)
        hint = (
            f" (moved to {moved})"
            if moved
            else f" (did you mean '{close[0]}'?)"
            if close
            else f" (allowed: {', '.join(names)})"
        )
        out.add(f"{name}: unknown key{hint}")
    for f in t.fields:
        sub = f"{path}.{f.name}" if path else f.name
        if f.name not in data:
            out.add(f"{sub}: missing")
            continue
        inner, desc = unwrap(f.type)
        check_value(sub, data[f.name], inner, desc, out, choices_of(f.type))


# --------------------------------------------------------------------------- between keys
def _below(p: list[str], lo_name: str, lo, hi_name: str, hi, unit: str, why: str = "") -> None:
    """`lo` must be strictly below `hi`."""
    if not lo < hi:
        p.append(f"{lo_name}: {fmt(lo)}{unit} must be below {hi_name} ({fmt(hi)}{unit}){why}")


def cross_checks(c) -> list[str]:
    """Relations between keys that no single range can express (`c`: a built Config)."""
    p: list[str] = []
    ctl, tb, s, dt, cal, lp = c.controller, c.testbed, c.safety, c.drivetrain, c.calibration, c.loop
    p.extend(controller_problems(ctl, dt))
    if tb.l_min >= tb.l_max:
        p.append(f"testbed.l_min: {fmt(tb.l_min)} must be below the knee-stop leg length {tb.l_max:.4f}")
    if dt.alpha_bs <= dt.rho_bs:
        p.append(
            f"drivetrain.rho_bs: {fmt(dt.rho_bs)} must be below drivetrain.alpha_bs "
            f"({fmt(dt.alpha_bs)}): the screw would self-lock"
        )
    if dt.carriage_length >= dt.l_bs:
        p.append(f"drivetrain.carriage_length: {fmt(dt.carriage_length)} must be below drivetrain.l_bs")
    for lo, hi in (("x_h_min", "x_h_max"), ("x_f_min", "x_f_max"), ("phi_min", "phi_max"), ("x_bs_min", "x_bs_max")):
        _below(p, f"safety.{lo}", getattr(s, lo), f"safety.{hi}", getattr(s, hi), "")
    if s.x_h_min < s.x_h_max and not s.x_h_min <= tb.x_hs <= s.x_h_max:
        p.append(
            f"testbed.x_hs: {fmt(tb.x_hs)} is outside the plausible hip range [safety.x_h_min, safety.x_h_max] = "
            f"[{fmt(s.x_h_min)}, {fmt(s.x_h_max)}] [m]: the hip at rest would be a fault"
        )
    for name in ("pot", "pot_c2", "current_monitor"):
        sec = getattr(cal, name)
        _below(p, f"calibration.{name}.u_min", sec.u_min, f"calibration.{name}.u_max", sec.u_max, "")
    ser = c.hal.serial
    _below(p, "hal.serial.analog_v_min", ser.analog_v_min, "hal.serial.analog_v_max", ser.analog_v_max, " [V]")
    for key in ("analog_v_at_minus_imax", "analog_v_at_plus_imax"):
        v = getattr(ser, key)
        if ser.analog_v_min < ser.analog_v_max and not ser.analog_v_min <= v <= ser.analog_v_max:
            p.append(
                f"hal.serial.{key}: {fmt(v)} [V] is outside the ESCON input range [hal.serial.analog_v_min, "
                f"hal.serial.analog_v_max] = [{fmt(ser.analog_v_min)}, {fmt(ser.analog_v_max)}] [V]"
            )
    if ser.analog_v_at_minus_imax == ser.analog_v_at_plus_imax:
        p.append(
            f"hal.serial.analog_v_at_minus_imax: {fmt(ser.analog_v_at_minus_imax)} [V] must differ from "
            "hal.serial.analog_v_at_plus_imax (the set value would not depend on the current)"
        )
    if c.hal.backend == "serial" and (lp.rate_hz > P.RATE_MAX_HZ or 1e6 / lp.rate_hz != int(1e6 / lp.rate_hz)):
        p.append(
            f"loop.rate_hz: {fmt(lp.rate_hz)} [Hz] is not a rate the DAQ bridge samples at (hal.backend: serial): "
            f"at most {P.RATE_MAX_HZ} Hz, with a period of whole microseconds"
        )
    if c.hal.backend == "serial" and ser.port == emulators.MYRIO_PORT:
        if c.sim.clock != "wallclock":
            p.append(
                f"hal.serial.port: {emulators.MYRIO_PORT} (the myRIO bridge program under qemu) keeps its own clock, "
                "as on the myRIO: it needs sim.clock wallclock (hopperd run --sim --bridge --wallclock)"
            )
        if ser.setpoint != "analog":
            p.append(
                f"hal.serial.setpoint: {describe(ser.setpoint)}: the myRIO drives the ESCON's set value from its "
                f"analog output (MSP C AO0, docs/myrio.md); hal.serial.port {emulators.MYRIO_PORT} needs analog"
            )
    if ser.pwm_duty_at_minus_imax == ser.pwm_duty_at_plus_imax:
        p.append(
            f"hal.serial.pwm_duty_at_minus_imax: {fmt(ser.pwm_duty_at_minus_imax)} must differ from "
            "hal.serial.pwm_duty_at_plus_imax (the set value would not depend on the current)"
        )
    co = c.hal.canopen
    if co.host_node_id == co.node_id:
        p.append(
            f"hal.canopen.host_node_id: {co.host_node_id} must differ from hal.canopen.node_id "
            "(two nodes with one id on the bus)"
        )
    period = 1.0 / lp.rate_hz
    if lp.spin >= period:
        p.append(f"loop.spin: {fmt(lp.spin)} [s] must be below the tick period 1/loop.rate_hz ({period:g} s)")
    if c.sim.study and c.hal.backend not in emulators.BACKENDS:  # the simulator's own backends run its studies
        p.append(
            f"sim.actuator: {describe(c.sim.actuator)} is the simulator's study mode (the rig's current, voltage, "
            f"monitor and cable limits lifted); hal.backend {describe(c.hal.backend)} drives hardware and refuses "
            'it (use hal.backend: sim, or sim.actuator: "escon")'
        )
    if lp.pace != 1.0 and timing.profile(c) != timing.VIRTUAL:
        p.append(
            f"loop.pace: {fmt(lp.pace)} needs virtual time (sim.clock: lockstep on the simulated test bed); hardware "
            "and the wall-clock simulator run at 1"
        )
    for key in ("heartbeat_timeout", "heartbeat_timeout_virtual"):
        v = getattr(lp, key, None)
        if v is not None and v <= period:
            p.append(f"loop.{key}: {fmt(v)} [s] must be longer than the tick period 1/loop.rate_hz ({period:g} s)")
    fox = getattr(c, "foxglove", None)
    if fox is not None:
        p += _foxglove_checks(fox, lp.rate_hz)
    return p


def _foxglove_checks(fox, rate_hz: float) -> list[str]:
    """The viewer server's address is an IP address (no name lookups at start), its /state rate at most the
    loop's, and systemd's client allow-list only widens a server that is reachable from outside at all."""
    import ipaddress

    p: list[str] = []
    try:
        loopback = ipaddress.ip_address(fox.host).is_loopback
    except ValueError:
        p.append(
            f"foxglove.host: {fox.host!r} is not an IP address (127.0.0.1 = this machine only, 0.0.0.0 = every "
            "interface, or one of this machine's addresses)"
        )
        loopback = True
    if fox.state_hz > rate_hz:
        p.append(
            f"foxglove.state_hz: {fmt(fox.state_hz)} [Hz] is above loop.rate_hz ({fmt(rate_hz)} Hz): /state "
            "has one row per tick at most"
        )
    for i, net in enumerate(fox.allow_from):
        try:
            ipaddress.ip_network(net, strict=False)
        except ValueError:
            p.append(f"foxglove.allow_from[{i}]: {net!r} is not an address or network (e.g. 192.168.1.0/24)")
    if fox.allow_from and loopback:
        p.append(
            f"foxglove.allow_from: {fox.allow_from} needs a non-loopback foxglove.host ({fox.host!r} is reachable "
            "from this machine only)"
        )
    return p


# --------------------------------------------------------------------------- this machine
def _ranges(cpus) -> str:
    """{0, 1, 2, 5} -> '0-2, 5'."""
    out: list[str] = []
    run: list[int] = []
    for c in sorted(cpus):
        if run and c == run[-1] + 1:
            run.append(c)
        else:
            if run:
                out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
            run = [c]
    if run:
        out.append(f"{run[0]}-{run[-1]}" if len(run) > 1 else str(run[0]))
    return ", ".join(out)


def host_checks(c, cpus: set[int] | None = None) -> list[str]:
    """What depends on the machine that loads the file (the daemon runs there): `loop.cpu` must be a CPU this process
    may use, and sim.true_state (a simulate() study) is off.

    `cpus`: the usable CPUs (default: this process's affinity). Only `load()` calls this: a
    running daemon moves itself off the loop's CPU, so a configuration rebuilt in it later
    (`set`, the RT child) must not be judged against its own, narrowed affinity."""
    problems = []
    if c.sim.true_state:  # only simulate() feeds the plant's state to the controller
        problems.append(
            "sim.true_state: true is a study of simulate() (hopperd sweep, hopperd reproduce); the "
            "daemon's controller always runs on its own estimate (allowed here: false)"
        )
    cpu = c.loop.cpu
    if cpu < 0:
        return problems
    cpus = os.sched_getaffinity(0) if cpus is None else cpus
    if cpu in cpus:
        return problems
    return problems + [
        f"loop.cpu: {cpu} is not a CPU this process may use (allowed: -1 = no affinity, or one of "
        f"{_ranges(cpus)}; {len(cpus)} usable)"
    ]
