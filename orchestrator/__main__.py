"""``python -m orchestrator``: the command line (same as the ``orchestrator`` console script)."""

import sys

from orchestrator.cli.main import main

sys.exit(main())
