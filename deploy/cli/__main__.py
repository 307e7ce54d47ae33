"""``python -m eaog.deploy.cli``: the ``eaog`` command (the profiles start services so)."""

import sys

from eaog.deploy.cli import main

if __name__ == "__main__":
    sys.exit(main())
