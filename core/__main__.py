"""`python -m core ...`: the command line of Scan to Rig (see core/cli.py)."""
import sys

from .cli import main

sys.exit(main())
