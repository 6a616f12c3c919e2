"""The Teensy 4.x sketch compiles as C++ against the core (stand-in Arduino headers: a syntax and type check, not a Teensy build)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

from hal.bridge_firmware import host

SKETCH = host.HERE / "teensy41" / "teensy41.ino"
STUBS = host.HERE / "tests" / "arduino_stub"


@pytest.mark.parametrize("defines", [[], ["-DBRIDGE_TEENSY_SPI_DAC"], ["-DBRIDGE_TEENSY_WDT=0"]])
def test_the_sketch_compiles_against_the_core(defines):
    cxx = shutil.which("g++") or shutil.which("c++") or shutil.which("clang++")
    if cxx is None:
        pytest.skip("no C++ compiler")
    r = subprocess.run([cxx, "-std=c++17", "-Wall", "-Wextra", "-Werror", "-x", "c++", *defines, "-I", str(STUBS),
                        "-I", str(host.HERE), "-fsyntax-only", str(SKETCH)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
