"""`sim-vehicle`'s console script: sim_vehicle.cli.main, or one line naming the extra if numpy/scipy are missing.

Installed without the `sim` extra, importing the simulator fails on numpy; this prints

    sim-vehicle: numpy is not installed: install the 'sim' extra (pip install 'altguard[sim]')

and exits 2 instead of a traceback (as altguard_tools.launch does for the tools).
"""

from __future__ import annotations

import sys

EXIT_MISSING_EXTRA = 2
SIM_MODULES = ("numpy", "scipy")


def main() -> int:
    try:
        from sim_vehicle.cli import main as cli_main
        return int(cli_main() or 0)
    except ModuleNotFoundError as e:
        top = (e.name or "").split(".", 1)[0]
        if top not in SIM_MODULES:
            raise
        print(f"sim-vehicle: {top} is not installed: install the 'sim' extra (pip install 'altguard[sim]')",
              file=sys.stderr)
        return EXIT_MISSING_EXTRA
