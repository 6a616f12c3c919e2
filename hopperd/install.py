"""`hopperd install-service` (being built)."""

from __future__ import annotations

import sys


def main(args) -> int:
    print("hopperd install-service: not built yet", file=sys.stderr)
    return 2
