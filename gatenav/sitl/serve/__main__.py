"""``python -m gatenav.sitl.serve``: the SITL as a vehicle on the wire (see the package docstring)."""

import sys

from gatenav.sitl.serve import main

sys.exit(main())
