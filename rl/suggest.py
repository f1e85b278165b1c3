"""Close-match suggestions for a misspelt name (a config key, a task, a choice): ``did you mean 'x'?``.

A shared leaf module (standard library only): the config checks of :mod:`rl.schemas` and the
commands' error lines of :mod:`rl.cli` word their suggestions the same way.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

#: how alike a suggestion must be (difflib's ratio); 0.6 is difflib's default, which already
#: pairs 'episods' with 'episodes' and 'lift_cub' with 'lift_cube' but not unrelated names
CUTOFF = 0.6


def close_match(word: str, options: Iterable[str]) -> str | None:
    """The option most like ``word``, or ``None`` when none is alike enough."""
    found = difflib.get_close_matches(word, list(options), n=1, cutoff=CUTOFF)
    return found[0] if found else None


def did_you_mean(word: str, options: Iterable[str], prefix: str = "") -> str:
    """``"did you mean 'PREFIX+match'?"`` for the closest option, or ``""`` when there is none."""
    match = close_match(word, options)
    return f"did you mean '{prefix}{match}'?" if match is not None else ""
