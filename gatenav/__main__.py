"""``python -m gatenav``: the ``gatenav`` command (``gatenav.cli``), for an environment without its script."""

import sys

from gatenav.cli import main

if __name__ == "__main__":
    sys.exit(main())
