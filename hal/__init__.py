"""Hardware abstraction: the Backend interface, sample/command records and the real backends."""

from hal.backend import Backend
from hal.types import Capabilities, Command, Sample

__all__ = ["Backend", "Capabilities", "Command", "Sample"]
