"""``python -m workbench.review``: the command is :mod:`workbench.review.cli`."""

import sys

from workbench.review.cli import main

sys.exit(main())
