"""``python -m peer``: the peer process (same as the ``peer`` console script)."""

import sys

from peer.process.main import main

sys.exit(main())
