"""The one error root of lanebench, shared by every package.

Every subclass also subclasses the builtin it refines, so ``except ValueError``
keeps working for callers that do not know lanebench.
"""

from __future__ import annotations

import difflib
import math


class LanebenchError(Exception):
    """Root of every error lanebench raises on purpose."""


class ConfigError(LanebenchError, ValueError):
    """A configuration value is missing, of the wrong type or out of range.

    ``field`` names the offending field and ``value`` holds what was given, so a
    caller (the suite loader) can prefix the file and the location.
    """

    def __init__(self, field: str, value: object, reason: str):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"field '{field}' = {value!r}: {reason}")


class UnknownNameError(LanebenchError, KeyError):
    """A controller, reference or trigger kind that is not registered."""

    def __init__(self, what: str, name: str, known: list[str]):
        self.what, self.name, self.known = what, name, sorted(known)
        hint = did_you_mean(name, known)
        super().__init__(f"unknown {what} {name!r}{hint}; known: {', '.join(self.known) or 'none'}")

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]


def check_number(field: str, value, sign: str = "", unit: str = "") -> float:
    """``value`` as a float, or ConfigError naming ``field``: a finite number (bools are not numbers),
    ``sign`` "positive" (> 0), "non-negative" (>= 0) or "" (any), ``unit`` e.g. "s" for the message."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    if ok and (sign == "positive" and value <= 0 or sign == "non-negative" and value < 0):
        ok = False
    if not ok:
        raise ConfigError(field, value, f"must be a {sign + ' ' if sign else ''}finite number{f' [{unit}]' if unit else ''}")
    return float(value)


def check_keys(table: dict, known, prefix: str = "", owner: str = "") -> None:
    """ConfigError for the first key of ``table`` not in ``known``, with a "did you mean" and the known keys;
    the field is ``prefix + key`` (e.g. ``scenarios[0].limits.``), ``owner`` names whose key it is."""
    known = list(known)
    for key in table:
        if key not in known:
            raise ConfigError(f"{prefix}{key}", table[key], f"unknown key{' of ' + owner if owner else ''}"
                                                              f"{did_you_mean(key, known)}; known: {', '.join(known)}")


def did_you_mean(name: str, known: list[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest known name, or an empty string."""
    close = difflib.get_close_matches(name, known, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
