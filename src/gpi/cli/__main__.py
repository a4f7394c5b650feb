"""`python -m gpi.cli`: the `gpi` command."""

import sys

from gpi.cli import main

sys.exit(main())
