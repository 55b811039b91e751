"""The names a plugin may take: its entry point's, which the site, the ledger and the ratings
call it by, so a vendor must not be able to pick one that reads as another's.

- **ASCII only**: lowercase letters and digits, words joined by single ``-`` or ``_``, a letter
  first, at most 32 characters (``lmрc`` with a Cyrillic ``р`` is refused).
- **Not the site's**: ``local-pi``, ``site``, ``platform`` and the other :data:`RESERVED` names
  (and names that read as them) are the platform's own.
- **Not confusable**: names are compared by their *skeleton* (``_`` read as ``-``, ``0`` as
  ``o``, ``1`` as ``l``, ``rn`` as ``m``, ``vv`` as ``w``, as a reader may misread them); two
  plugins whose skeletons match claim one name (``registry.py`` decides who gets it).
"""

from __future__ import annotations

import re

NAME = re.compile(r"[a-z][a-z0-9]*(?:[-_][a-z0-9]+)*")
MAX_NAME = 32
#: the site's and the platform's own names (the local PI's is ``cloudapc.site.LOCAL_PI_NAME``)
RESERVED = frozenset({"local-pi", "site", "platform", "cloudapc", "echo", "oracle", "shadow",
                      "selector", "fallback", "operator", "admin", "none", "unsigned"})
#: misreadings of ASCII, applied in this order
_CONFUSABLE = (("_", "-"), ("rn", "m"), ("vv", "w"), ("0", "o"), ("1", "l"))


def skeleton(name: str) -> str:
    """What a reader may take ``name`` for."""
    out = name.lower()
    for seen, read in _CONFUSABLE:
        out = out.replace(seen, read)
    return out


_RESERVED_SKELETONS = {skeleton(n): n for n in RESERVED}


def shown(name: str) -> str:
    """``name`` as it may be printed and recorded: ASCII, anything else escaped (``lm\\u0440c``),
    so that a name never reads as another."""
    return name.encode("ascii", "backslashreplace").decode()


def name_problem(name: str) -> str | None:
    """Why ``name`` may not be a plugin's name, or None."""
    if not name.isascii() or not NAME.fullmatch(name) or len(name) > MAX_NAME:
        return (f"its name '{shown(name)}' is not ASCII lowercase letters and digits joined by '-' "
                f"or '_' (a letter first, at most {MAX_NAME} characters)")
    reserved = _RESERVED_SKELETONS.get(skeleton(name))
    if reserved is not None:
        return (f"its name {name!r} is the site's own" if reserved == name else
                f"its name {name!r} reads as {reserved!r}, the site's own")
    return None
