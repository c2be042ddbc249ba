"""`python -m sim_vehicle`: same as `sim-vehicle` (see sim_vehicle.cli; sim_vehicle.launch for a missing extra)."""

import sys

from .launch import main

sys.exit(main())
