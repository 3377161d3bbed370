"""The one error root of lanebench, shared by every package.

Every subclass also subclasses the builtin it refines, so ``except ValueError``
keeps working for callers that do not know lanebench.
"""

from __future__ import annotations

import difflib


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


def did_you_mean(name: str, known: list[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest known name, or an empty string."""
    close = difflib.get_close_matches(name, known, n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""
