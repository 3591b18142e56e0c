"""``python -m sim``: the same as the installed ``stereo-soccer`` command."""
import sys

from sim.cli import main

sys.exit(main())
