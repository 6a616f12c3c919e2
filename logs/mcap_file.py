"""One MCAP recording file: its schemas and channels (/state, /loop_stats, /events, /params), chunked writes, a durable close."""

from __future__ import annotations

import os
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from logs.schema import channel_schemas

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}


class McapFile:
    """One open recording file with its channels registered."""

    def __init__(self, path: Path, rec: dict, columns, kinds, metadata: dict[str, str]):
        self.path = path
        self.stream = open(path, "wb")
        self.writer = Writer(self.stream, chunk_size=int(rec["chunk_size"]), compression=_COMPRESSION[rec["compression"]])
        self.writer.start(profile="", library=f"hopperd {metadata.get('version', '')}")
        w = self.writer
        self.ch = {topic: w.register_channel(topic, "json", w.register_schema(name, "jsonschema", schema))
                   for topic, (name, schema) in channel_schemas(columns, kinds).items()}
        w.add_metadata("hopperd", metadata)
        self.seq = {k: 0 for k in self.ch}
        self.t_open = time.monotonic()
        self.messages = 0

    def add(self, topic: str, log_time_ns: int, data: bytes) -> None:
        self.writer.add_message(self.ch[topic], log_time=log_time_ns, data=data, publish_time=log_time_ns,
                                sequence=self.seq[topic])
        self.seq[topic] += 1
        self.messages += 1

    def size(self) -> int:
        return self.stream.tell()

    def flush(self) -> None:
        self.writer.flush()  # finishes the open chunk and writes it out
        self.stream.flush()
        os.fsync(self.stream.fileno())

    def close(self) -> None:
        try:
            self.writer.finish()
            self.stream.flush()
            os.fsync(self.stream.fileno())
        finally:
            self.stream.close()
