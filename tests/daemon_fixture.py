"""The daemon harness for tests (it lives in the package because `hopperd selftest` uses it too)."""

from hopperd.tools.harness import Daemon  # noqa: F401
