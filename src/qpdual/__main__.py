"""``python -m qpdual``: the same command line as ``qpdual``."""

import sys

from qpdual.cli import main

sys.exit(main())
