"""Decode speed per stream against faery, expelliarmus and evlib, and streaming RSS; prints JSON.

Same as `edge-ttc bench decode --json` (see its --help). Peers are optional:
`pip install -e '.[bench]'`.
"""

import sys

from edge_ttc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "decode", "--json", *sys.argv[1:]]))
