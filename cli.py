"""The ``nhoa-gen`` command line as a script (``python cli.py ...``): the code is in
:mod:`generator.cli`, which ``import cli`` also gives (``cli.main``)."""
from __future__ import annotations

import sys

try:                                    # importing CasADi takes a moment: Ctrl-C may come here
    from generator.cli import *         # noqa: F403 (the command line's names, for ``import cli``)
    from generator.cli import entry, main  # noqa: F401
except KeyboardInterrupt:
    print("nhoa-gen: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    sys.exit(entry())
