"""`python -m hopperd` runs the command line."""

import sys

from hopperd.cli import main

sys.exit(main())
