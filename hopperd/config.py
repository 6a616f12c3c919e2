"""The whole configuration: typed frozen structs, YAML loading with per-key errors, YAML output.

Load = shipped defaults (`default_config.yaml`) deep-merged with the user's file, then every
key checked against its struct: one error per problem, naming the key path, the value given
and what is allowed. Unknown keys are errors with a did-you-mean. Nothing is built from an
invalid configuration. `dump_yaml` writes the effective configuration with each key's unit.
"""

from __future__ import annotations

import difflib
import json
import math
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import msgspec.inspect as mi
import yaml
from msgspec import Meta

from control.params import Calibration, Controller, DriveTrain, Estimator, Params, Safety, TestBed, flag, num
from sim_backend.params import Sim

DEFAULT_CONFIG_NAME = "default_config.yaml"


# --------------------------------------------------------------------------- runtime sections
class Loop(Params):
    rate_hz: num("[Hz] control loop rate", ge=10, le=10000)
    rt_priority: num("[-] SCHED_FIFO priority of the RT loop (0 = do not ask)", ge=0, le=99, kind=int)
    cpu: num("[-] CPU the RT loop is pinned to (-1 = no affinity)", ge=-1, le=1023, kind=int)
    spin: num("[s] busy-wait tail before each deadline (0 = sleep only)", ge=0, le=1e-3)
    lock_memory: flag("mlockall the RT process when permitted")
    overrun_budget: num("[ticks] overruns within overrun_window that raise FAULT", ge=1, kind=int)
    overrun_window: num("[s] window over which overruns are counted", gt=0, le=3600)
    heartbeat_timeout: num("[s] supervisor faults when the RT heartbeat is older than this", gt=0, le=10)
    heartbeat_timeout_virtual: num("[s] the same in virtual time (sim.clock: lockstep), where a stalled host only delays the run: a loop that is alive but has not ticked for this long is hung", gt=0, le=60)
    ring_rows: num("[rows] shared-memory tick ring size (the recorder may lag this many ticks)", ge=64, le=1 << 22, kind=int)
    tare_time: num("[s] homing: drive off, sensors averaged for the tare", gt=0, le=60)
    slack_current: num("[A] homing: current that takes up the cable slack", ge=0, le=5)
    slack_force: num("[N] homing: cable force that means the slack is taken up", gt=0, le=500)
    homing_timeout: num("[s] homing faults if the slack is not taken up within this", gt=0, le=600)
    stop_ramp: num("[A/s] stopping: rate at which the current ramps to zero", gt=0)
    lower_current: num("[A] stopping: current that back-drives the screw to let the leg down", ge=-5, le=0)
    rest_height: num("[m] stopping: the hip counts as down within this of its stop", gt=0, le=0.1)
    rest_speed: num("[m/s] stopping ends when the hip moves slower than this on its stop", gt=0, le=1)
    stop_timeout: num("[s] stopping ends at the latest after this", gt=0, le=600)


class Serial(Params):
    port: Annotated[str, Meta(min_length=1, description="serial device (or pyserial URL) of the DAQ bridge; \"sim\" = the emulated bridge on the simulated test bed")]
    baudrate: num("[baud] serial line rate", ge=9600, kind=int)
    watchdog_timeout: num("[s] bridge disables the drive after this long without a valid command", gt=0, le=1)
    loss_budget: num("[-] fraction of lost sample frames within loss_window that raises FAULT", gt=0, le=1)
    loss_window: num("[s] sliding window over which lost sample frames are counted", gt=0, le=60)
    link_timeout: num("[s] no valid frame for this long = link lost", gt=0, le=1)
    handshake_timeout: num("[s] open() gives up when the bridge has not answered HELLO within this", gt=0, le=10)
    setpoint: Annotated[Literal["analog", "pwm"], Meta(description="how the bridge drives the ESCON set value")]
    setpoint_i_max: num("[A] current at the set-value end points (ESCON Studio scaling)", gt=0, le=50)
    analog_v_at_minus_imax: num("[V] set-value voltage for -i_max (ESCON Studio scaling)", ge=-10, le=10)
    analog_v_at_plus_imax: num("[V] set-value voltage for +i_max", ge=-10, le=10)
    pwm_duty_at_minus_imax: num("[-] PWM duty for -i_max (ESCON: 0.1)", ge=0, le=1)
    pwm_duty_at_plus_imax: num("[-] PWM duty for +i_max (ESCON: 0.9)", ge=0, le=1)
    pwm_hz: num("[Hz] PWM set-value frequency (ESCON: 10 Hz - 5 kHz)", ge=10, le=5000)
    analog_v_min: num("[V] ESCON analog set-value input range, low end", ge=-10, le=0)
    analog_v_max: num("[V] ESCON analog set-value input range, high end", ge=0, le=10)
    analog_bits: num("[bit] ESCON analog set-value input resolution", ge=8, le=16, kind=int)
    ready_timeout: num("[s] enabled drive without Ready (or without the bridge's enable) this long = drive fault", gt=0, le=1)
    monitor_tolerance: num("[A] largest |monitor current - set value| that is not a mismatch (ripple +-1 A, Fig. 5.4)", gt=0, le=50)
    monitor_persistence: num("[s] a monitor mismatch lasting this long = drive fault", gt=0, le=1)


class Canopen(Params):
    interface: Annotated[str, Meta(min_length=1, description="python-can interface (socketcan, pcan, ...; loopback: the simulated drive's bus)")]
    channel: Annotated[str, Meta(min_length=1, description="python-can channel (can0, ...; loopback: GROUP:PORT)")]
    bitrate: num("[bit/s] CAN bit rate", ge=10000, le=1000000, kind=int)
    node_id: num("[-] CANopen node id of the EPOS4 drive", ge=1, le=127, kind=int)
    heartbeat_period: num("[s] host heartbeat period (also the drive's producer time 0x1017)", ge=0.001, le=10)
    rated_torque: num("[N m] drive's rated torque 0x6076 (target torque is per mille of it)", gt=0)
    host_node_id: num("[-] node id the host's heartbeat is sent under (the drive's 0x1016 watches it)",
                      ge=1, le=127, kind=int)
    consumer_time: num("[s] drive quick-stops (0x6007 = 3) when the host heartbeat is older than this (0x1016)",
                       ge=0.001, le=65.535)
    link_timeout: num("[s] no TPDO from the drive for this long = link lost", gt=0, le=1)
    sdo_timeout: num("[s] wait for each SDO answer while configuring the drive at open", gt=0, le=10)
    increments_per_rev: num("[inc] encoder increments per motor turn (0x6064 scale)", ge=1, kind=int)


class Replay(Params):
    file: Annotated[str, Meta(description="recording to replay (replay backend)")]


class Hal(Params):
    backend: Annotated[Literal["sim", "serial", "canopen", "replay"], Meta(description="hardware backend")]
    serial: Serial
    canopen: Canopen
    replay: Replay


class Recording(Params):
    enabled: flag("record every run")
    directory: Annotated[str, Meta(min_length=1, description="directory for .mcap files (relative = to the cwd)")]
    chunk_size: num("[byte] MCAP chunk size (a crash loses at most about one chunk)", ge=4096, kind=int)
    compression: Annotated[Literal["zstd", "lz4", "none"], Meta(description="MCAP chunk compression")]
    split_size: num("[byte] start a new file after this many bytes", ge=1 << 20, kind=int)
    split_duration: num("[s] start a new file after this long", gt=0)
    pretrigger: num("[s] a new file starts with this much of what came before it", ge=0, le=10)
    note: Annotated[str, Meta(description="operator note written into the recording metadata")]


class Api(Params):
    socket_path: Annotated[str, Meta(min_length=1, description="control socket path (Unix domain)")]
    socket_group: Annotated[str, Meta(description="group owning the socket (empty = the daemon's group)")]
    allowed_uids: Annotated[list[int], Meta(description="peer uids allowed besides the daemon's own and root")]
    allowed_gids: Annotated[list[int], Meta(description="peer gids allowed besides the socket group")]
    max_line: num("[byte] longest request line accepted", ge=256, kind=int)
    telemetry_hz: num("[Hz] telemetry subscription rate", gt=0, le=1000)


class Config(Params):
    testbed: TestBed
    drivetrain: DriveTrain
    calibration: Calibration
    estimator: Estimator
    controller: Controller
    safety: Safety
    loop: Loop
    hal: Hal
    sim: Sim
    recording: Recording
    api: Api


# --------------------------------------------------------------------------- errors
class ConfigError(ValueError):
    """An invalid configuration; `problems` lists one message per problem."""

    def __init__(self, problems: list[str], source: str = "config"):
        self.problems = problems
        self.source = source
        super().__init__(f"{source}: {len(problems)} problem(s)\n" + "\n".join(f"  {p}" for p in problems))


# --------------------------------------------------------------------------- YAML
class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads `1e6`-style floats (YAML 1.2), which YAML 1.1 takes as strings."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _parse_yaml(text: str, source: str) -> dict:
    try:
        data = yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as exc:
        raise ConfigError([f"YAML syntax error: {exc}"], source) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"the top level must be a mapping of sections, got {type(data).__name__}"], source)
    return data


def default_text() -> str:
    return resources.files("hopperd").joinpath(DEFAULT_CONFIG_NAME).read_text()


def default_dict() -> dict:
    return _parse_yaml(default_text(), DEFAULT_CONFIG_NAME)


def merge(base: dict, over: dict) -> dict:
    """Deep-merge `over` onto `base` (mappings merge key by key, everything else replaces)."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = value
    return out


# --------------------------------------------------------------------------- checking
def _describe(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (dict, list)):
        return f"a {type(value).__name__}"
    return repr(value) if not isinstance(value, bool) else str(value).lower()


def _unwrap(t):
    """Strip Metadata wrappers; return (inner type info, description)."""
    desc = ""
    while isinstance(t, mi.Metadata):
        desc = (t.extra_json_schema or {}).get("description", desc)
        t = t.type
    return t, desc


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _check_number(path: str, value: Any, t, unit: str) -> list[str]:
    kind = "an integer" if isinstance(t, mi.IntType) else "a number"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return [f"{path}: {_describe(value)} is not {kind}{unit}"]
    if isinstance(t, mi.IntType) and not isinstance(value, int):
        return [f"{path}: {_describe(value)} is not {kind}{unit}"]
    if isinstance(value, float) and not math.isfinite(value):
        return [f"{path}: {_describe(value)} is not a finite number{unit}"]
    if t.ge is not None and value < t.ge:
        return [f"{path}: {_fmt(value)} is below the minimum {_fmt(t.ge)}{unit}"]
    if t.gt is not None and value <= t.gt:
        return [f"{path}: {_fmt(value)} must be greater than {_fmt(t.gt)}{unit}"]
    if t.le is not None and value > t.le:
        return [f"{path}: {_fmt(value)} is above the maximum {_fmt(t.le)}{unit}"]
    if t.lt is not None and value >= t.lt:
        return [f"{path}: {_fmt(value)} must be less than {_fmt(t.lt)}{unit}"]
    return []


def _check_value(path: str, value: Any, t, desc: str) -> list[str]:
    m = re.match(r"\[([^\]]+)\]", desc)
    unit = f" [{m.group(1)}]" if m else ""
    if isinstance(t, mi.StructType):
        return _check_struct(path, value, t)
    if isinstance(t, (mi.FloatType, mi.IntType)):
        return _check_number(path, value, t, unit)
    if isinstance(t, mi.BoolType):
        return [] if isinstance(value, bool) else [f"{path}: {_describe(value)} is not true or false"]
    if isinstance(t, mi.StrType):
        if not isinstance(value, str):
            return [f"{path}: {_describe(value)} is not a string"]
        if t.min_length and len(value) < t.min_length:
            return [f"{path}: must not be empty"]
        return []
    if isinstance(t, mi.LiteralType):
        if value in t.values and type(value) is type(t.values[0]):
            return []
        allowed = ", ".join(_describe(v) for v in t.values)
        return [f"{path}: {_describe(value)} is not one of {allowed}"]
    if isinstance(t, mi.ListType):
        if not isinstance(value, list):
            return [f"{path}: {_describe(value)} is not a list"]
        item, _ = _unwrap(t.item_type)
        out: list[str] = []
        for i, v in enumerate(value):
            out += _check_value(f"{path}[{i}]", v, item, desc)
        return out
    raise TypeError(f"config checker does not know type {t!r} at {path}")  # a programming error


def _check_struct(path: str, data: Any, t: mi.StructType) -> list[str]:
    where = path or "the top level"
    if not isinstance(data, dict):
        return [f"{where}: {_describe(data)} is not a mapping"]
    names = [f.name for f in t.fields]
    problems = []
    for key in data:
        if key not in names:
            close = difflib.get_close_matches(str(key), names, n=1)
            hint = f" (did you mean '{close[0]}'?)" if close else f" (allowed: {', '.join(names)})"
            problems.append(f"{path + '.' if path else ''}{key}: unknown key{hint}")
    for f in t.fields:
        sub = f"{path}.{f.name}" if path else f.name
        if f.name not in data:
            problems.append(f"{sub}: missing")
            continue
        inner, desc = _unwrap(f.type)
        problems += _check_value(sub, data[f.name], inner, desc)
    return problems


def _cross_checks(c: Config) -> list[str]:
    """Relations between keys that no single range can express."""
    p = []
    ctl, tb, s = c.controller, c.testbed, c.safety
    if ctl.x_h_minus >= ctl.x_h_plus:
        p.append(f"controller.x_h_minus: {_fmt(ctl.x_h_minus)} must be below controller.x_h_plus ({_fmt(ctl.x_h_plus)})")
    if ctl.x0 >= ctl.l0:
        p.append(f"controller.x0: {_fmt(ctl.x0)} must be below controller.l0 ({_fmt(ctl.l0)})")
    if ctl.thermal.i_cont >= ctl.thermal.i_peak:
        p.append(
            f"controller.thermal.i_cont: {_fmt(ctl.thermal.i_cont)} must be below "
            f"controller.thermal.i_peak ({_fmt(ctl.thermal.i_peak)})"
        )
    if tb.l_min >= tb.l_max:
        p.append(f"testbed.l_min: {_fmt(tb.l_min)} must be below the knee-stop leg length {tb.l_max:.4f}")
    if c.drivetrain.alpha_bs <= c.drivetrain.rho_bs:
        p.append(
            f"drivetrain.rho_bs: {_fmt(c.drivetrain.rho_bs)} must be below drivetrain.alpha_bs "
            f"({_fmt(c.drivetrain.alpha_bs)}): the screw would self-lock"
        )
    if c.drivetrain.carriage_length >= c.drivetrain.l_bs:
        p.append(f"drivetrain.carriage_length: {_fmt(c.drivetrain.carriage_length)} must be below drivetrain.l_bs")
    for lo, hi, sec in (
        ("x_h_min", "x_h_max", s),
        ("x_f_min", "x_f_max", s),
        ("phi_min", "phi_max", s),
        ("x_bs_min", "x_bs_max", s),
    ):
        if getattr(sec, lo) >= getattr(sec, hi):
            p.append(f"safety.{lo}: {_fmt(getattr(sec, lo))} must be below safety.{hi} ({_fmt(getattr(sec, hi))})")
    for sec_name, sec in (("calibration.pot", c.calibration.pot), ("calibration.current_monitor", c.calibration.current_monitor)):
        if sec.u_min >= sec.u_max:
            p.append(f"{sec_name}.u_min: {_fmt(sec.u_min)} must be below {sec_name}.u_max ({_fmt(sec.u_max)})")
    return p


def from_dict(data: dict, source: str = "config") -> Config:
    """Validate a complete configuration mapping and build the structs; raise ConfigError listing every problem."""
    problems = _check_struct("", data, mi.type_info(Config))
    if problems:
        raise ConfigError(problems, source)
    cfg = msgspec.convert(data, Config)
    problems = _cross_checks(cfg)
    if problems:
        raise ConfigError(problems, source)
    return cfg


def load(path: str | Path | None = None, overrides: dict | None = None) -> Config:
    """Defaults, merged with the YAML file at `path` (if any) and then `overrides`, validated."""
    data = default_dict()
    source = DEFAULT_CONFIG_NAME
    if path is not None:
        source = str(path)
        try:
            text = Path(path).read_text()
        except FileNotFoundError:
            raise ConfigError([f"file not found: {path}"], source) from None
        except OSError as exc:
            raise ConfigError([f"cannot read {path}: {exc.strerror}"], source) from None
        data = merge(data, _parse_yaml(text, source))
    if overrides:
        data = merge(data, overrides)
    return from_dict(data, source)


def nest(changes: dict[str, Any]) -> dict:
    """`{"controller.delta_w": 3}` → `{"controller": {"delta_w": 3}}`."""
    over: dict = {}
    for key, value in changes.items():
        node = over
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = value
    return over


def replace(cfg: Config, changes: dict[str, Any]) -> Config:
    """A new Config with dotted keys changed (`{"controller.delta_w": 3}`), validated like a file."""
    return from_dict(merge(to_dict(cfg), nest(changes)), "set")


def assignments(texts) -> dict:
    """Command-line `KEY=VALUE` texts as one nested override mapping."""
    return nest(dict(parse_assignment(t) for t in texts or []))


def parse_assignment(text: str) -> tuple[str, Any]:
    """`KEY=VALUE` from the command line; VALUE is read as a YAML scalar (numbers, true/false, strings)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError([f"{text!r}: expected KEY=VALUE, e.g. controller.delta_w=3"], "command line")
    return key.strip(), _parse_yaml(f"v: {raw}", "command line")["v"]


# --------------------------------------------------------------------------- output
def to_dict(cfg: Config) -> dict:
    return msgspec.to_builtins(cfg)


def _scalar(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)  # shortest round-trip form; _Loader reads 1e-05 as a float
    return json.dumps(v)  # ints, strings and lists: JSON is valid flow YAML


def dump_yaml(cfg: Config | None = None) -> str:
    """The configuration as YAML, each key commented with its unit and meaning."""
    cfg = cfg if cfg is not None else load()
    lines = [
        "# hopperd configuration (SI units). Every key is listed with its unit and meaning.",
        "# A file you pass with --config only needs the keys it changes.",
    ]

    def walk(obj: Params, depth: int):
        for f in mi.type_info(type(obj)).fields:
            value = getattr(obj, f.name)
            _, desc = _unwrap(f.type)
            pad = "  " * depth
            if isinstance(value, Params):
                if depth == 0:
                    lines.append("")
                lines.append(f"{pad}{f.name}:" + (f"  # {desc}" if desc else ""))
                walk(value, depth + 1)
            else:
                lines.append(f"{pad}{f.name}: {_scalar(msgspec.to_builtins(value))}" + (f"  # {desc}" if desc else ""))

    walk(cfg, 0)
    return "\n".join(lines) + "\n"
