"""``python -m workbench.sim.fit_detector``: see :mod:`workbench.sim.cli.fit_detector`."""

import sys

from workbench.sim.cli.fit_detector import main

if __name__ == "__main__":
    sys.exit(main())
