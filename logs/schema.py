"""Topics, JSON schemas and message encoders of a hopperd recording (flat objects: numbers and booleans).

Schemas are plain JSON Schema (draft 2020-12) so Foxglove plots `/state.x_h` as it is; no
null or union types. JSON has no NaN: a non-finite value is written as null, which a
reader sees as a gap (and the tick's fault code says why).
"""

from __future__ import annotations

import json

import msgspec

STATE, LOOP_STATS, EVENTS, PARAMS, LOG = "/state", "/loop_stats", "/events", "/params", "/log"

LOOP_STATS_FIELDS = {
    "t": "number", "ticks": "integer", "wake_p50_us": "number", "wake_p99_us": "number", "wake_max_us": "number",
    "compute_p50_us": "number", "compute_p99_us": "number", "compute_max_us": "number",
    "overruns": "integer", "missed": "integer", "rows_lost": "integer",
}
EVENT_FIELDS = {"t": "number", "t_wall": "number", "kind": "string", "message": "string",
                "first_lost_seq": "integer", "last_lost_seq": "integer"}

_JSON_TYPE = {"float": "number", "int": "integer", "bool": "boolean"}


def object_schema(title: str, props: dict[str, str]) -> bytes:
    return json.dumps({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": {k: {"type": v} for k, v in props.items()},
        "required": list(props),
    }).encode()


def state_schema(columns: tuple[str, ...], kinds: tuple[str, ...]) -> bytes:
    return object_schema("hopperd.State", {c: _JSON_TYPE[k] for c, k in zip(columns, kinds)})


def params_schema() -> bytes:
    return json.dumps({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "hopperd.Params",
        "type": "object",
        "properties": {"t": {"type": "number"}, "controller": {"type": "object"}},
        "required": ["t", "controller"],
    }).encode()


class StateEncoder:
    """Row of float64 → JSON bytes with the right JSON type per column (measured: a few µs per row)."""

    def __init__(self, columns: tuple[str, ...], kinds: tuple[str, ...]):
        self.columns = columns
        self.int_idx = [i for i, k in enumerate(kinds) if k == "int"]
        self.bool_idx = [i for i, k in enumerate(kinds) if k == "bool"]
        self._enc = msgspec.json.Encoder()

    def encode(self, row: list) -> bytes:
        for i in self.int_idx:
            v = row[i]
            row[i] = int(v) if v == v and abs(v) != float("inf") else v
        for i in self.bool_idx:
            row[i] = bool(row[i])
        return self._enc.encode(dict(zip(self.columns, row)))
