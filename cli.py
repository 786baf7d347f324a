"""The ``nhoa-gen`` command line as a script (``python cli.py ...``): the code is in
:mod:`generator.cli`. ``import cli`` gives that module itself (so ``cli.main`` and a test's
``monkeypatch.setattr(cli, ...)`` act on the command line that runs)."""
from __future__ import annotations

import sys

try:                                    # importing CasADi takes a moment: Ctrl-C may come here
    import generator.cli
except KeyboardInterrupt:
    print("nhoa-gen: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

if __name__ == "__main__":
    sys.exit(generator.cli.entry())
sys.modules[__name__] = generator.cli
