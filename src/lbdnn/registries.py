"""What the three registries share (experiments, methods, networks): adding an entry, and the hint in
the error for an unknown name."""
from __future__ import annotations

import difflib


def did_you_mean(word, choices) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``choices`` to ``word``, or an empty string."""
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def add(table: dict, name: str, item, what: str, replace: bool = False):
    """``table[name] = item``; a name already there is a ``ValueError`` unless ``replace`` (``what``: "a method", …)."""
    if name in table and not replace:
        raise ValueError(f"{what} named {name!r} is already registered (replace=True redefines it)")
    table[name] = item
    return item
