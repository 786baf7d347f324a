"""The closest valid name to a misspelt one, for error messages (``did you mean ...?``)."""
from __future__ import annotations

import difflib
from typing import Iterable

CUTOFF = 0.6        # difflib's default similarity ratio: 'epsilom' ~ 'epsilon', not 'x4' ~ 'x1'


def closest(word: str, valid: Iterable[str]) -> str | None:
    """The valid name most similar to ``word`` (difflib's ratio at least CUTOFF), or None."""
    found = difflib.get_close_matches(word, sorted(set(valid)), n=1, cutoff=CUTOFF)
    return found[0] if found else None


def hint(word: str, valid: Iterable[str], quote: bool = True) -> str:
    """`` (did you mean 'x'?)`` for the closest valid name, or ``""``."""
    match = closest(word, valid)
    if match is None:
        return ""
    return f" (did you mean {match!r}?)" if quote else f" (did you mean {match}?)"
