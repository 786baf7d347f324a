"""``python -m generator``: the ``nhoa-gen`` command line."""
import sys

from .cli import entry

sys.exit(entry())
