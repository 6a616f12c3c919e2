"""The DAQ-bridge firmware: portable C core (bridge_*.c), the Teensy 4.x sketch and the host build (`host`).

The C sources are package data. `hal.bridge_firmware.host` compiles the core with the host
board shim (host/host_board.c) into a shared library at first use and loads it with ctypes,
so the simulated rig runs the same firmware as the real board.
"""
