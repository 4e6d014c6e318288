"""``python -m calharp``: the calharp command line."""

from .cli import entry

entry()
