"""``python -m calharp``: the calharp command line."""

import sys

from .cli import main

sys.exit(main())
