"""``python -m haptic_coop.peer``: the peer process (same as the ``peer`` console script)."""

import sys

from haptic_coop.peer.process.main import main

sys.exit(main())
