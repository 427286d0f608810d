"""`python -m core ...`: the command line of Scan to Rig (see core/app/cli.py)."""
import sys

from .app.cli import main

sys.exit(main())
