"""A small synchronous client of the control socket (for the CLI, scripts and tests)."""

from __future__ import annotations

import json
import socket


class DaemonError(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(f"{code}: {message}")
        self.code, self.message = code, message


class Client:
    def __init__(self, path: str, timeout: float = 5.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout)
        try:
            self.sock.connect(path)
        except OSError as exc:
            self.sock.close()
            raise DaemonError("unreachable", f"cannot connect to {path}: {exc.strerror or exc}") from None
        self.file = self.sock.makefile("rb")

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def read(self) -> dict:
        line = self.file.readline()
        if not line:
            raise DaemonError("disconnected", "the daemon closed the connection")
        return json.loads(line)

    def call(self, cmd: str, **args) -> dict:
        """Send one request; return the response, raise DaemonError on a structured error."""
        try:
            self.send_raw(json.dumps({"cmd": cmd, **args}).encode() + b"\n")
        except (BrokenPipeError, ConnectionResetError):
            pass  # the daemon may have answered (e.g. "forbidden") and closed before reading: read that answer
        try:
            resp = self.read()
        except ConnectionResetError:
            raise DaemonError("disconnected", "the daemon reset the connection") from None
        if not resp.get("ok"):
            err = resp.get("error", {})
            raise DaemonError(err.get("code", "?"), err.get("message", "?"))
        return resp

    def close(self) -> None:
        self.file.close()
        self.sock.close()

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def call(path: str, cmd: str, timeout: float = 5.0, **args) -> dict:
    with Client(path, timeout) as c:
        return c.call(cmd, **args)
