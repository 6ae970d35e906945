"""``python -m tracker.track``: the command is :mod:`tracker.cli.track`."""

import sys

from tracker.cli.track import main

if __name__ == "__main__":
    sys.exit(main())
