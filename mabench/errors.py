"""User-facing errors.

Every error a user can cause by a typo or a bad value is a :class:`MabenchError`: the CLI turns
it into a one-line message and exit status 2, never a traceback.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable


class MabenchError(ValueError):
    """A user mistake (bad name, bad option, bad input), with a message that says how to fix it."""


class UnknownNameError(MabenchError, KeyError):
    """An unknown scenario, agent, suite or option name."""

    def __init__(self, kind: str, given: str, valid: Iterable[str], of: str = ""):
        valid = sorted(valid)
        close = difflib.get_close_matches(str(given), valid, n=3, cutoff=0.4)
        if not close:  # a case slip (MPC for mpc, PAPER for paper)
            lower = {v.lower(): v for v in valid}
            close = [lower[c] for c in difflib.get_close_matches(str(given).lower(), list(lower), n=3, cutoff=0.4)]
        hint = f" Did you mean {', '.join(repr(c) for c in close)}?" if close else ""
        expected = f"Expected one of: {', '.join(valid)}." if valid else "There are none to choose from."
        super().__init__(f"unknown {kind} {given!r}{' ' + of if of else ''}.{hint} {expected}")
        self.kind, self.given, self.valid, self.close = kind, given, valid, close

    def __str__(self) -> str:  # KeyError would otherwise repr() the message
        return self.args[0]
