"""Entry point of `hopperd tui` (the app itself is being built)."""

from __future__ import annotations

import sys


def main(args) -> int:
    print("hopperd tui: not built yet", file=sys.stderr)
    return 2
