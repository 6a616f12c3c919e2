"""The Backend interface every hardware (or simulated, or replayed) device set implements."""

from __future__ import annotations

import abc

from hal.types import Capabilities, Command, Sample


class Backend(abc.ABC):
    """Read the newest sample, write a command; never block the loop, never raise in it.

    `read()` returns the backend's own `Sample` object, overwritten by the next call: copy
    what must be kept. A lost link or device fault is reported in `Sample.status`, not raised.
    """

    capabilities: Capabilities

    @abc.abstractmethod
    def open(self) -> None:
        """Connect and start streaming; the drive stays disabled."""

    @abc.abstractmethod
    def read(self) -> Sample:
        """The newest sample (non-blocking)."""

    @abc.abstractmethod
    def write(self, cmd: Command) -> None:
        """Send the current set value and enable; in lock-step backends this advances one tick."""

    @abc.abstractmethod
    def close(self) -> None:
        """Disable the drive and release the device. Safe to call twice."""

    def __enter__(self) -> "Backend":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
