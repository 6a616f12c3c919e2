"""`hopperd calibrate load-cell|pot FILE.csv`: a sensor's calibration from measured pairs, printed as the config's YAML
block and one JSON line.

The CSV has a header naming its columns (load cell: `mass_kg,voltage_v` for a table taken at the
amplifier's output, what the DAQ reads, or `mass_kg,sensor_mv` for one taken at the sensor, before
the K = 100 differential amplifier of (3.9), as the thesis took its; potentiometer:
`position_m,voltage_v`; other columns are ignored), then one pair per line; blank lines and
lines starting with `#` are skipped. A sensor table is turned into amplifier volts with
`calibration.load_cell_*.amp_gain` (`control.calibration.amp_volts`). The fit
(`control.calibration.fit_calibration`) finds a
dead zone or non-linear low range in the data, fits the rest and checks its residuals against
the tolerance (`--max-rms`, `--max-residual`). The line is put into the form of the law the
config holds — (3.4) for the drive-train cell, (3.8) for the ground-reaction cell, the linear
pot law — and the block is checked by loading it onto the base configuration (`--config`, or
the shipped defaults) before it is printed. The last line of the output is one JSON object,
for example `{"kg_per_v": ..., "offset_kg": ..., "dead_zone_below_kg": ..., "rms_kg": ...,
"n_used": ..., "n_total": ..., "table_at": "sensor"}` (kg_per_v and offset_kg per amplifier volt). The
line's zero is the law's u_zero and its slope k_den (k_scale kept); the pre-load F_pl of (3.4) stays the
configured one (the cell is calibrated free).

Exit codes: 0 printed; 1 the file cannot be read or is not a calibration table (the message
names the line); 2 the base configuration is invalid; 3 the data were refused (not linear within
the tolerance, a slope the law cannot hold, or values outside the config's ranges).
"""

from __future__ import annotations

import csv
import json
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass

import msgspec.inspect as mi

from control import calibration as K
from control.params import LoadCellDt
from hopperd import config as cfgmod
from hopperd.config_check import unwrap

EXIT_FILE = 1
EXIT_REFUSED = 3
VOLTAGE = "voltage_v"  # at the amplifier's output (what the DAQ reads)
SENSOR_MV = "sensor_mv"  # at the sensor, before the amplifier (load cells)
MAX_BYTES = 16 << 20  # a calibration table is a few hundred lines; a file larger than this is not one


class CsvError(ValueError):
    """A calibration table that cannot be read; the message names the file and the line."""


@dataclass(frozen=True)
class Sensor:
    """One kind of sensor the command calibrates: its CSV column, unit, default tolerance and config form."""

    column: str  # the quantity's CSV column
    unit: str
    slope_key: str  # JSON names
    rms_max: float  # [unit] default tolerance: rms residual
    worst_max: float  # [unit] default tolerance: largest residual
    choices: dict[str, str]  # --cell/--pot value -> calibration section
    option: str
    fields: tuple[str, ...]  # the keys the law uses (the YAML block; those the section has)
    to_config: Callable  # (fit, section struct, g) -> the section with the fitted line


def _load_cell(fit: K.SensorFit, lc, g: float):
    if isinstance(lc, LoadCellDt):
        return K.lc_dt_from_fit(fit.per_v, fit.offset, lc)
    return K.lc_grf_from_fit(fit.per_v, fit.offset, lc)


SENSORS = {
    "load-cell": Sensor(
        "mass_kg",
        "kg",
        "kg_per_v",
        0.1,
        0.3,
        {"dt": "load_cell_dt", "grf": "load_cell_grf"},
        "--cell",
        ("u_zero", "k_den", "k_scale"),
        _load_cell,
    ),
    "pot": Sensor(
        "position_m",
        "m",
        "m_per_v",
        0.0005,
        0.0015,
        {"foot": "pot", "c2": "pot_c2"},
        "--pot",
        ("u_zero", "m_per_v"),
        lambda fit, p, g: K.pot_from_fit(fit.per_v, fit.offset, p),
    ),
}


# --------------------------------------------------------------------------- the table
def read_pairs(
    path: str, column: str, voltages: tuple[str, ...] = (VOLTAGE,)
) -> tuple[list[float], list[float], list[int], str]:
    """(quantities, voltages, line numbers, the voltage column's name) of a calibration table; CsvError naming
    the line when it is not one. `voltages`: the voltage columns the sensor may have (one of them per file)."""
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_BYTES + 1)
    except OSError as exc:
        raise CsvError(f"{path}: {exc.strerror or exc}") from None
    if len(raw) > MAX_BYTES:
        raise CsvError(f"{path}: larger than {MAX_BYTES >> 20} MiB; a calibration table is a few hundred lines")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        lineno = raw[: exc.start].count(b"\n") + 1
        raise CsvError(f"{path}:{lineno}: not UTF-8 text (byte 0x{raw[exc.start]:02x})") from None
    want = " or ".join(f"'{column},{v}'" for v in voltages)
    qs: list[float] = []
    us: list[float] = []
    lines: list[int] = []
    header = None
    for lineno, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        cells = [c.strip() for c in next(csv.reader([stripped]))]
        if header is None:
            names = [c.lower() for c in cells]
            have = [v for v in voltages if v in names]
            if column not in names or len(have) != 1:
                why = "two voltage columns: say which end of the chain the table is" if len(have) > 1 else "got"
                raise CsvError(
                    f"{path}:{lineno}: expected the header {want} (the columns' names), {why} {stripped[:80]!r}"
                )
            volt_col = have[0]
            header = (len(cells), names.index(column), names.index(volt_col))
            continue
        if len(cells) != header[0]:
            raise CsvError(
                f"{path}:{lineno}: {len(cells)} column(s) where the header has {header[0]}: {stripped[:80]!r}"
            )
        pair = []
        for idx, name in ((header[1], column), (header[2], volt_col)):
            try:
                v = float(cells[idx])
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise CsvError(f"{path}:{lineno}: {cells[idx][:40]!r} in column {name} is not a finite number")
            pair.append(v)
        qs.append(pair[0])
        us.append(pair[1])
        lines.append(lineno)
    if header is None:
        raise CsvError(f"{path}: no header line (expected {want}, then one pair per line)")
    if len(qs) < K.MIN_PAIRS:
        raise CsvError(f"{path}: {len(qs)} pair(s) after the header; a calibration needs at least {K.MIN_PAIRS}")
    return qs, us, lines, volt_col


# --------------------------------------------------------------------------- output
def _yaml_float(v: float) -> str:
    """The shortest round-trip form, with a '.' in the mantissa (YAML 1.1 reads `1e-05` as a string)."""
    text = repr(float(v))
    mant, e, exp = text.partition("e")
    return f"{mant}.0e{exp}" if e and "." not in mant else text


def yaml_block(section: str, struct, fields: tuple[str, ...]) -> str:
    """`calibration: SECTION:` with `fields` of `struct`, each commented with its unit and meaning."""
    info = mi.type_info(type(struct))
    assert isinstance(info, mi.StructType)  # a calibration section is a Struct
    docs = {f.name: unwrap(f.type)[1] for f in info.fields}
    lines = ["calibration:", f"  {section}:"]
    lines += [f"    {name}: {_yaml_float(getattr(struct, name))}  # {docs[name]}" for name in fields]
    return "\n".join(lines) + "\n"


def summary(kind: str, sensor: Sensor, fit: K.SensorFit, struct) -> dict:
    """The JSON line's figures."""
    u = sensor.unit
    out: dict[str, float | None] = {sensor.slope_key: fit.per_v}
    out.update({"offset_kg": fit.offset} if kind == "load-cell" else {"u_zero": struct.u_zero})
    out.update(
        {
            f"dead_zone_below_{u}": fit.linear_from,
            f"rms_{u}": fit.rms,
            f"worst_{u}": fit.worst,
            "n_used": fit.n_used,
            "n_total": fit.n_total,
        }
    )
    return out


# --------------------------------------------------------------------------- the command
def run(args) -> int:
    kind = args.sensor
    sensor = SENSORS[kind]
    who = f"hopperd calibrate {kind}"
    voltages = (VOLTAGE, SENSOR_MV) if kind == "load-cell" else (VOLTAGE,)
    try:
        qs, us, lines, volt_col = read_pairs(args.file, sensor.column, voltages)
    except CsvError as exc:
        print(f"{who}: {exc}", file=sys.stderr)
        return EXIT_FILE
    cfg = cfgmod.load(args.config)  # an invalid base: ConfigError, exit 2 (hopperd.cli)
    section = sensor.choices[args.which]
    at_sensor = volt_col == SENSOR_MV
    if at_sensor:  # (3.9): what the amplifier, and so the DAQ and the law, makes of the sensor's mV
        lc = getattr(cfg.calibration, section)
        us = [K.amp_volts(u * 1e-3, lc) for u in us]
    rms_max = sensor.rms_max if args.max_rms is None else args.max_rms
    worst_max = sensor.worst_max if args.max_residual is None else args.max_residual
    try:
        fit = K.fit_calibration(qs, us, rms_max=rms_max, worst_max=worst_max, unit=sensor.unit)
        base = getattr(cfg.calibration, section)
        struct = sensor.to_config(fit, base, cfg.testbed.g)
        fields = tuple(f for f in sensor.fields if f in struct.__struct_fields__)  # (3.8) has no pre-load
        block = yaml_block(section, struct, fields)
        cfgmod.load(args.config, {"calibration": {section: {f: getattr(struct, f) for f in fields}}})
    except K.CalibrationError as exc:
        line = f" (line {lines[exc.index]})" if exc.index is not None else ""
        print(f"{who}: {args.file}: refused: {exc}{line}", file=sys.stderr)
        return EXIT_REFUSED
    except cfgmod.ConfigError as exc:
        print(
            f"{who}: {args.file}: refused: the fitted values do not make a valid configuration: "
            f"{'; '.join(exc.problems)}",
            file=sys.stderr,
        )
        return EXIT_REFUSED
    u = sensor.unit
    used = (
        f"linear from {fit.linear_from:g} {u} up (the {fit.n_total - fit.n_used} pair(s) below are the "
        f"non-linear low range)"
        if fit.linear_from is not None
        else "no non-linear low range found"
    )
    print(f"# {who} {args.file} ({sensor.option[2:]} {args.which}): {fit.n_used} of {fit.n_total} pairs, {used}")
    if at_sensor:
        lc = getattr(cfg.calibration, section)
        print(
            f"# the table was taken at the sensor (sensor_mv): amplifier volts = {lc.amp_gain:g} x sensor volts "
            f"(3.9; calibration.{section}.amp_gain)"
        )
    print(
        f"# fit: {fit.per_v:.6g} {u}/V, offset {fit.offset:.6g} {u}; rms {fit.rms:.3g} {u}, worst "
        f"{fit.worst:.3g} {u} (allowed {rms_max:g}, {worst_max:g})"
    )
    if kind == "load-cell":
        shipped = K.load_cell_gain(base, cfg.testbed.g) / cfg.testbed.g
        ratio = fit.per_v / shipped
        if not 0.5 < ratio < 2.0:
            print(
                f"# warning: the fitted slope is {ratio:.3g} x the configured one: check the table's unit "
                f"({SENSOR_MV} in millivolts, {VOLTAGE} in volts) and the cell"
            )
    if section == "load_cell_dt":
        print(
            f"# the cell's zero is at {struct.u_zero:.6g} V (u_zero); the pre-load F_pl stays {struct.f_preload:g} N "
            "(the cell was calibrated free; the tare at homing removes what the pre-loaded cable reads at rest)"
        )
    sys.stdout.write(block)
    figures = summary(kind, sensor, fit, struct)
    if kind == "load-cell":
        figures["table_at"] = "sensor" if at_sensor else "amplifier"
    print(json.dumps(figures))
    return 0


def add_parser(sub) -> None:
    """`hopperd calibrate load-cell|pot FILE.csv` on the command line's sub-parsers."""
    pc = sub.add_parser(
        "calibrate", help="a sensor's calibration from measured pairs: the config block and one JSON line"
    )
    csub = pc.add_subparsers(dest="sensor", required=True, metavar="SENSOR")
    for kind, s in SENSORS.items():
        what = (
            "load cell: columns mass_kg,voltage_v"
            if kind == "load-cell"
            else "potentiometer: columns position_m,voltage_v"
        )
        p = csub.add_parser(kind, help=f"fit a {what}")
        cols = (
            f"{s.column},{VOLTAGE} (or {s.column},{SENSOR_MV}: taken at the sensor)"
            if kind == "load-cell"
            else f"{s.column},{VOLTAGE}"
        )
        p.add_argument("file", metavar="FILE.csv", help=f"calibration table with the header {cols}")
        p.add_argument(
            s.option,
            dest="which",
            choices=list(s.choices),
            default=next(iter(s.choices)),
            help=f"which {kind.replace('-', ' ')} (default {next(iter(s.choices))})",
        )
        p.add_argument("--config", help="base configuration (its constants and ranges; default: the shipped defaults)")
        p.add_argument(
            "--max-rms",
            type=float,
            metavar=s.unit.upper(),
            help=f"largest rms residual accepted [{s.unit}] (default {s.rms_max:g})",
        )
        p.add_argument(
            "--max-residual",
            type=float,
            metavar=s.unit.upper(),
            help=f"largest single residual accepted [{s.unit}] (default {s.worst_max:g})",
        )
        p.set_defaults(func=run)
