"""`python -m core ...`: the command line of Scan to Rig (see core/cli.py)."""
import sys

from .app.cli import main

sys.exit(main())
