"""The daemon harness for tests (it lives in the package because `hopperd selftest` uses it too)."""

from hopperd.harness import TOLERANT, Daemon  # noqa: F401
