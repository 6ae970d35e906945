"""``python -m tracker.fit``: the command is :mod:`tracker.cli.fit`."""

import sys

from tracker.cli.fit import main

if __name__ == "__main__":
    sys.exit(main())
