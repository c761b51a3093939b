"""``python -m lpac_physics``: the ``lpac-physics`` command line (``console``)."""

import sys

from lpac_physics.console import main

sys.exit(main())
