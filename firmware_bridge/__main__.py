"""``python -m firmware_bridge --serial PORT``: the listener, without edge-ttc installed."""

import sys

from firmware_bridge.cli import main

sys.exit(main())
