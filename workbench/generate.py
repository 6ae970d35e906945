"""``python -m workbench.generate``: see :mod:`workbench.sim.cli.generate`."""

import sys

from workbench.sim.cli.generate import main

if __name__ == "__main__":
    sys.exit(main())
