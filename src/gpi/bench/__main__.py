"""`python -m gpi.bench` = `gpi bench latency`."""

import sys

from gpi.cli import main

sys.exit(main(["bench", "latency", *sys.argv[1:]]))
