"""``python -m firmware_bridge --serial PORT``: the listener, without edge-ttc installed."""

import sys

from firmware_bridge.cli_listen import main

sys.exit(main())
