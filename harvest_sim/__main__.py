"""``python -m harvest_sim`` runs the command line."""

import sys

from harvest_sim.cli import main

sys.exit(main())
