"""``python -m eaog.services.world``: the command line only (see ``node.py``)."""

import sys

from eaog.services.program import main_of

if __name__ == "__main__":
    sys.exit(main_of("world"))
