"""argparse types shared by the subcommands: integers with a range, and a message that says it."""

from __future__ import annotations

import argparse


def _int_at_least(low: int, expected: str):
    """An argparse type: an integer >= ``low``, else an error naming ``expected``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


def _int_range(low: int, high: int):
    """An argparse type: an integer in [low, high]."""
    at_least = _int_at_least(low, f"an integer in [{low}, {high}]")

    def parse(text: str) -> int:
        value = at_least(text)
        if value > high:
            raise argparse.ArgumentTypeError(f"expected an integer in [{low}, {high}], got {value}")
        return value

    return parse


_integer = _int_at_least(-(2**63), "an integer")  # its range is checked with the rest of a configuration
_positive_int = _int_at_least(1, "a positive integer")
_seed = _int_at_least(0, "an integer >= 0")
