"""The whole configuration: typed frozen structs, YAML loading with per-key errors, YAML output.

Load = shipped defaults (`default_config.yaml`) deep-merged with the user's file, then every
key checked against its struct (`config_check`): one error per problem, naming the key path,
the value given and what is allowed. Unknown and duplicate keys are errors; a file above
MAX_CONFIG_BYTES is refused unread. Nothing is built from an invalid configuration.
`dump_yaml` writes the effective configuration with each key's unit.
"""

from __future__ import annotations

import json
import re
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import yaml
from msgspec import Meta

from control.params import (
    Calibration,
    Controller,
    DriveTrain,
    Estimator,
    Experiment,
    Homing,
    Params,
    Safety,
    Stopping,
    TestBed,
    flag,
    num,
)
from hal.config import Hal
from hopperd.config_check import (
    Problems,
    check_struct,
    cross_checks,
    describe,
    host_checks,
    struct_info,
    unwrap,
)
from sim_backend.physics.params import Sim

DEFAULT_CONFIG_NAME = "default_config.yaml"


# --------------------------------------------------------------------------- runtime sections
class Loop(Params, frozen=True):
    rate_hz: Annotated[float, num("[Hz] control loop rate", ge=10, le=10000)]
    rt_priority: Annotated[
        int,
        num(
            "[-] SCHED_FIFO priority of the RT loop in real time (0 = do not ask; in virtual time the loop never "
            "takes one)",
            ge=0,
            le=99,
        ),
    ]
    cpu: Annotated[int, num("[-] CPU the RT loop is pinned to (-1 = no affinity)", ge=-1, le=1023)]
    spin: Annotated[float, num("[s] busy-wait tail before each deadline (0 = sleep only)", ge=0, le=1e-3)]
    lock_memory: Annotated[bool, flag("mlockall the RT process when permitted")]
    overrun_budget: Annotated[int, num("[ticks] overruns within overrun_window that raise FAULT", ge=1)]
    overrun_window: Annotated[float, num("[s] window over which overruns are counted", gt=0, le=3600)]
    heartbeat_timeout: Annotated[
        float, num("[s] supervisor faults when the RT heartbeat is older than this", gt=0, le=10)
    ]
    pace: Annotated[
        float,
        num(
            "[-] virtual time only (sim.clock: lockstep): loop ticks per wall-clock period; 1 = real time, 4 = four "
            "times "
            "as fast (the physics is the same, only the wall clock between ticks shrinks)",
            gt=0,
            le=100,
        ),
    ]
    heartbeat_timeout_virtual: Annotated[
        float,
        num(
            "[s] the same in virtual time (sim.clock: lockstep), where a stalled host only delays the run: a loop that "
            "is "
            "alive but has not ticked for this long is hung",
            gt=0,
            le=60,
        ),
    ]
    ring_rows: Annotated[
        int, num("[rows] shared-memory tick ring size (the recorder may lag this many ticks)", ge=64, le=1 << 22)
    ]


class Recording(Params, frozen=True):
    enabled: Annotated[bool, flag("record every run")]
    directory: Annotated[str, Meta(min_length=1, description="directory for .mcap files (relative = to the cwd)")]
    chunk_size: Annotated[int, num("[byte] MCAP chunk size (a crash loses at most about one chunk)", ge=4096)]
    compression: Annotated[Literal["zstd", "lz4", "none"], Meta(description="MCAP chunk compression")]
    split_size: Annotated[int, num("[byte] start a new file after this many bytes", ge=1 << 20)]
    split_duration: Annotated[float, num("[s] start a new file after this long", gt=0)]
    pretrigger: Annotated[float, num("[s] a new file starts with this much of what came before it", ge=0, le=10)]
    note: Annotated[str, Meta(description="operator note written into the recording metadata")]
    required: Annotated[
        bool,
        flag(
            "home and start are refused while recording is enabled but cannot work (false: run unrecorded, with a "
            "warning)"
        ),
    ]
    min_free_mb: Annotated[
        float,
        num(
            "[MB] free space kept on the recording disk: below it the open file is closed, indexed, and recording "
            "stops "
            "until there is room",
            ge=0,
        ),
    ]


class Api(Params, frozen=True):
    socket_path: Annotated[str, Meta(min_length=1, description="control socket path (Unix domain)")]
    socket_group: Annotated[str, Meta(description="group owning the socket (empty = the daemon's group)")]
    allowed_uids: Annotated[list[int], Meta(description="peer uids allowed besides the daemon's own and root")]
    allowed_gids: Annotated[list[int], Meta(description="peer gids allowed besides the socket group")]
    max_line: Annotated[int, num("[byte] longest request line accepted", ge=256)]
    telemetry_hz: Annotated[float, num("[Hz] telemetry subscription rate", gt=0, le=1000)]
    max_clients: Annotated[
        int,
        num(
            "[-] connections served at once; beyond it a connection gets one request, and only estop and "
            "status are served (the e-stop is never refused), anything else is refused with the reason",
            ge=1,
            le=1024,
        ),
    ]
    idle_timeout: Annotated[
        float,
        num(
            "[s] a connection that sends no request for this long is closed (a subscription never idles)",
            gt=0,
            le=86400,
        ),
    ]


class Foxglove(Params, frozen=True):
    enabled: Annotated[
        bool,
        flag(
            "serve the live channels to the Foxglove app over WebSocket (read-only; control stays on the Unix socket)"
        ),
    ]
    host: Annotated[
        str,
        Meta(
            min_length=1,
            description=(
                "IP address the WebSocket server binds to (127.0.0.1 = this machine only; 0.0.0.0 = every interface)"
            ),
        ),
    ]
    port: Annotated[
        int,
        num(
            "[-] TCP port of the WebSocket server (0 = any free port, named in the start event and in status)",
            ge=0,
            le=65535,
        ),
    ]
    state_hz: Annotated[
        float, num("[Hz] /state message rate (decimated from the loop rate; loop.rate_hz = every tick)", gt=0, le=10000)
    ]
    allow_from: Annotated[
        list[str],
        Meta(
            description=(
                "client addresses or networks (CIDR) the installed systemd unit lets reach the server besides "
                "localhost (IPAddressAllow=); only with a non-loopback host"
            )
        ),
    ]
    backlog: Annotated[
        int,
        num(
            "[messages] per viewer: a viewer that falls this far behind loses its oldest messages, nobody else's",
            ge=16,
            le=1 << 20,
        ),
    ]


class Config(Params, frozen=True):
    testbed: TestBed
    drivetrain: DriveTrain
    calibration: Calibration
    estimator: Estimator
    controller: Controller
    safety: Safety
    homing: Homing
    stopping: Stopping
    experiment: Experiment
    loop: Loop
    hal: Hal
    sim: Sim
    recording: Recording
    api: Api
    foxglove: Foxglove


# --------------------------------------------------------------------------- errors
class ConfigError(ValueError):
    """An invalid configuration; `problems` lists one message per problem (capped, see config_check)."""

    def __init__(self, problems: list[str], source: str = "config", total: int | None = None):
        self.problems = problems
        self.source = source
        n = len(problems) if total is None else total
        if n == 1:  # one line
            super().__init__(f"{source}: {problems[0]}")
        else:
            super().__init__(f"{source}: {n} problem(s)\n" + "\n".join(f"  {p}" for p in problems))


def _raise(problems: Problems, source: str) -> None:
    if problems:
        raise ConfigError(problems.as_list(), source, problems.total)


# --------------------------------------------------------------------------- YAML
MAX_CONFIG_BYTES = (
    1 << 20
)  # a configuration file larger than this is refused unread (it is copied into every recording)


_SafeLoader: type[yaml.SafeLoader] = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml parses ~10x faster


class _Loader(_SafeLoader):  # type: ignore[valid-type,misc]  # the base is chosen at import, as above
    """SafeLoader that also reads `1e6`-style floats (YAML 1.2), which YAML 1.1 takes as strings,
    and collects duplicate keys in a mapping (`duplicates`) instead of letting the last one win."""

    def __init__(self, stream):
        super().__init__(stream)
        self.duplicates = Problems()

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen: dict = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                line = key_node.start_mark.line + 1
                n = len(seen)
                try:
                    first = seen.setdefault(key, line)
                except TypeError:
                    continue  # an unhashable key: the base class reports it
                if len(seen) == n:  # the key was there already
                    self.duplicates.add(
                        f"line {line}: duplicate key {describe(key)} "
                        f"(first given at line {first}; each key may appear once per mapping)"
                    )
        return super().construct_mapping(node, deep)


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
    loader = _Loader(text)
    try:
        data = loader.get_single_data()
    except yaml.YAMLError as exc:
        raise ConfigError([f"YAML syntax error: {exc}"], source) from None
    except RecursionError:
        raise ConfigError(["YAML nested too deeply (a configuration is a few levels of mappings)"], source) from None
    except ValueError as exc:  # Python refuses to read an integer of more than 4300 digits (int_max_str_digits)
        digits = re.search(r"has (\d+) digits", str(exc))
        what = f"an integer of {digits[1]} digits" if digits else f"a value that cannot be read ({exc})"
        raise ConfigError([f"{what}: no configuration value is that long"], source) from None
    finally:
        loader.dispose()
    _raise(loader.duplicates, source)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError([f"the top level must be a mapping of sections, got {type(data).__name__}"], source)
    return data


PRESET_PREFIX = "preset:"


def presets() -> list[str]:
    """The configuration overlays shipped with hopperd (`--config preset:NAME`)."""
    return sorted(
        p.name[:-5] for p in resources.files("hopperd").joinpath("presets").iterdir() if p.name.endswith(".yaml")
    )


def _read_text(path: str | Path, source: str) -> str:
    """The file's text, refused when it is larger than MAX_CONFIG_BYTES (read no further than that) or not UTF-8.
    `preset:NAME` is the overlay hopperd/presets/NAME.yaml."""
    if str(path).startswith(PRESET_PREFIX):
        name = str(path)[len(PRESET_PREFIX) :]
        if name not in presets():
            raise ConfigError([f"no preset {name!r}: the presets are {', '.join(presets())}"], source)
        return resources.files("hopperd").joinpath("presets", name + ".yaml").read_text(encoding="utf-8")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_CONFIG_BYTES + 1)
    except FileNotFoundError:
        raise ConfigError([f"file not found: {path}"], source) from None
    except OSError as exc:
        raise ConfigError([f"cannot read {path}: {exc.strerror or exc}"], source) from None
    if len(raw) > MAX_CONFIG_BYTES:
        try:
            size = f"{Path(path).stat().st_size} bytes"
        except OSError:
            size = "more bytes"
        raise ConfigError(
            [
                f"file size: {size} is above the limit of {MAX_CONFIG_BYTES} bytes (1 MiB; "
                "a configuration lists only the keys it changes)"
            ],
            source,
        )
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError([f"not UTF-8 text: byte {exc.start} is 0x{raw[exc.start]:02x}"], source) from None


def overlay(path: str | Path) -> dict:
    """The mapping of a configuration overlay (a file or `preset:NAME`) as written, not merged onto the defaults."""
    return _parse_yaml(_read_text(path, str(path)), str(path))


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


def from_dict(data: dict, source: str = "config") -> Config:
    """Validate a complete configuration mapping and build the structs; raise ConfigError listing every problem."""
    problems = Problems()
    check_struct("", data, struct_info(Config), problems)
    _raise(problems, source)
    cfg = msgspec.convert(data, Config)
    crossed = cross_checks(cfg)
    if crossed:
        raise ConfigError(crossed, source)
    return cfg


def load(path: str | Path | None = None, overrides: dict | None = None, *, this_host: bool = False) -> Config:
    """Defaults, merged with the YAML file at `path` (if any) and then `overrides`, validated.

    `this_host`: also check what depends on the machine the loop will run on (config_check.host_checks:
    loop.cpu). Asked for by `run`, `sim` and `config check`; not by the clients (`estop` reads the
    socket path from the config and must work on any machine)."""
    data = default_dict()
    source = DEFAULT_CONFIG_NAME
    if path is not None:
        source = str(path)
        data = merge(data, _parse_yaml(_read_text(path, source), source))
    if overrides:
        data = merge(data, overrides)
    cfg = from_dict(data, source)
    problems = host_checks(cfg) if this_host else []
    if problems:
        raise ConfigError(problems, source)
    return cfg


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
        for f in struct_info(type(obj)).fields:
            value = getattr(obj, f.name)
            _, desc = unwrap(f.type)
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
