"""``python -m workbench.batch``: see :mod:`workbench.batch.cli`."""

import sys

from workbench.batch.cli import main

sys.exit(main())
