"""``python -m haptic_coop.orchestrator``: the command line (same as the ``orchestrator`` console script)."""

import sys

from haptic_coop.orchestrator.cli.main import main

sys.exit(main())
