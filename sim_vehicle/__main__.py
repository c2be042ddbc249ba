"""`python -m sim_vehicle`: same as `sim-vehicle` (see sim_vehicle.cli)."""

import sys

from .cli import main

sys.exit(main())
