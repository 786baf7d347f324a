"""Progress bars for the ``progress(done, total)`` callbacks of ``generator.run``, ``sweep.run``
and ``simulate_compiled``: tqdm's (``tqdm.auto``: a widget in a notebook, text on a terminal),
with the rate and the time left.

    from generator.tools import progress, sweep
    result = sweep.run(design, 10_000, progress=progress.bar("trajectories"))
"""
from __future__ import annotations

import os
import sys
import weakref
from typing import Any, TextIO


class Bar:
    """``bar(done, total)`` draws the bar (made at the first call, closed once ``done`` reaches
    ``total``; a later call with a smaller ``done`` starts a new one). ``disable``: draw
    nothing (the CLI's choice when stderr is not a terminal, or with ``-q``)."""

    def __init__(self, unit: str, disable: bool = False, file: TextIO | None = None) -> None:
        self.unit = unit
        self.disable = disable
        self.file = file
        self._bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        if self.disable:
            return
        if self._bar is not None and done < self._bar.n:
            self.close()
        if self._bar is None:
            from tqdm.auto import tqdm

            file = self.file or sys.stderr
            self._bar = tqdm(total=total, unit=f" {self.unit}", file=file, leave=True,
                             **_shape(file))
            _OPEN.add(self)
        self._bar.update(done - self._bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        _OPEN.discard(self)


def _shape(file: Any) -> dict[str, Any]:
    """tqdm's size arguments: the terminal's, followed as it is resized; 80 x 24 for a terminal
    that reports no size (a bare pty: tqdm would then draw nothing)."""
    try:
        size = os.get_terminal_size(file.fileno())
    except (AttributeError, OSError, ValueError):    # not a terminal (io.UnsupportedOperation
        return {}                                     # is an OSError and a ValueError)
    if size.columns and size.lines:
        return {"dynamic_ncols": True}
    return {"ncols": size.columns or 80, "nrows": size.lines or 24}


#: the bars drawing now, so that a Ctrl-C can end their line before its message
_OPEN: "weakref.WeakSet[Bar]" = weakref.WeakSet()


def close_all() -> int:
    """Close every bar still drawing (a run stopped before its total); how many there were."""
    bars = list(_OPEN)
    for b in bars:
        b.close()
    return len(bars)


def bar(unit: str, disable: bool = False, file: TextIO | None = None) -> Bar:
    """A progress callback ``(done, total)`` counting ``unit`` (on stderr by default)."""
    return Bar(unit, disable, file)
