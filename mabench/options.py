"""Option checks shared by scenarios and agents: unknown names with close matches, and values
of the expected type and range (refused before any episode runs, never during one)."""

from __future__ import annotations

import difflib
import inspect
import numbers
from collections.abc import Callable, Iterable
from typing import Any

from mabench.errors import MabenchError, UnknownNameError


def check_names(what: str, given: Iterable[str], valid: Iterable[str], of: str = "") -> None:
    """Raise :class:`UnknownNameError` (with the valid names and a close match) for the first
    name in ``given`` that is not in ``valid``: "unknown <what> '<name>' <of>."."""
    valid = list(valid)
    for name in given:
        if name not in valid:
            raise UnknownNameError(what, name, valid, of=of)


TRUE_WORDS, FALSE_WORDS = ("1", "true", "yes", "on"), ("0", "false", "no", "off")
#: the largest integer option (solvers take C ints)
INT_MAX = 2**31 - 1


def check_value(
    where: str,
    name: str,
    value: Any,
    kind: type,
    low: float | None = None,
    high: float | None = None,
    choices: Iterable | None = None,
    positive: bool = False,
) -> Any:
    """``value`` as ``kind`` (str, bool, int, float), or a :class:`MabenchError` saying what was
    expected and what was given: NaN and infinities are refused for numbers, ``[low, high]``
    is a closed range, ``positive`` asks for > 0."""
    if kind is str:
        if not isinstance(value, str):
            raise MabenchError(f"{where}: option {name!r} expects a string, got {value!r} ({type(value).__name__})")
        if choices is not None and value not in tuple(choices):
            raise UnknownNameError("value", value, tuple(choices), of=f"for option {name!r} of {where}")
        return value
    if kind is bool:
        if isinstance(value, bool) or (hasattr(value, "dtype") and value.dtype == bool):
            return bool(value)
        word = str(value).lower() if isinstance(value, (str, int)) else None
        if word in TRUE_WORDS or word in FALSE_WORDS:
            return word in TRUE_WORDS
        raise MabenchError(f"{where}: option {name!r} expects a bool (true/false, yes/no, on/off, 1/0), got {value!r}")
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise MabenchError(f"{where}: option {name!r} expects an integer, got {value!r} ({type(value).__name__})")
        value = int(value)
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise MabenchError(f"{where}: option {name!r} expects a number, got {value!r} ({type(value).__name__})")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise MabenchError(f"{where}: option {name!r} expects a finite number, got {value!r}")
    else:
        return value
    if positive and not value > 0:
        raise MabenchError(f"{where}: option {name!r} expects a value > 0, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        span = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
        raise MabenchError(f"{where}: option {name!r} expects a value in {span}, got {value!r}")
    return value


def check_signature_options(
    where: str,
    func: Callable,
    options: dict[str, Any],
    positive: Iterable[str] = (),
    choices: dict[str, Iterable] | None = None,
    skip: Iterable[str] = (),
    bounds: dict[str, tuple[float, float]] | None = None,
) -> dict[str, Any]:
    """Check ``options`` against the keyword defaults of ``func``: a numeric default asks for a
    finite number >= 0 of that type (> 0 for the names in ``positive``; within ``bounds[name]``,
    a closed ``(low, high)``, if given), a bool for a bool, a
    string for a string (one of ``choices[name]`` if given). Options without a typed default
    (None, tuples) or named in ``skip`` are left to ``func``. Returns ``options`` with each checked
    value as its type reads it (``warm_start="no"`` -> False, an int for a float -> float)."""
    choices, bounds = choices or {}, bounds or {}
    params = inspect.signature(func).parameters
    out = dict(options)
    low: float | None
    high: float | None
    for name, value in options.items():
        p = params.get(name)
        if p is None or name in skip or p.default is inspect.Parameter.empty:
            continue
        default = p.default
        if isinstance(default, bool):
            out[name] = check_value(where, name, value, bool)
        elif isinstance(default, int):
            low, high = bounds.get(name, (0, INT_MAX))
            out[name] = check_value(where, name, value, int, low=low, high=high, positive=name in positive)
        elif isinstance(default, float):
            if isinstance(value, numbers.Integral) and not isinstance(value, bool):
                value = float(value)
            low, high = bounds.get(name, (0, None))
            out[name] = check_value(where, name, value, float, low=low, high=high, positive=name in positive)
        elif isinstance(default, str):
            out[name] = check_value(where, name, value, str, choices=choices.get(name))
    return out


def parse_key_values(pairs: list[str] | None, flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` command-line pairs of ``flag`` as a dict (values by :func:`parse_literal`)."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise MabenchError(f"{flag} expects KEY=VALUE, got {pair!r}")
        if key in out:
            raise MabenchError(
                f"{flag} {key}= is given twice ({out[key]!r} and {parse_literal(value)!r}): give it once"
            )
        out[key] = parse_literal(value)
    return out


def parse_literal(value: str) -> Any:
    """A command-line value: an int, a float, true/false, a tuple of numbers written with commas
    (``levels=1.0,0.7,0.4``), or the string itself."""
    if "," in value:
        parts = [parse_literal(p.strip()) for p in value.strip("()[] ").split(",") if p.strip()]
        if parts and all(isinstance(p, (int, float)) and not isinstance(p, bool) for p in parts):
            return tuple(parts)
    for cast in (int, float):
        try:
            return cast(value)
        except ValueError:
            pass
    if value.lower() in ("true", "false"):
        return value.lower() == "true"
    return value


def close_match(name: str, valid: Iterable[str]) -> str | None:
    found = difflib.get_close_matches(str(name), list(valid), n=1)
    return found[0] if found else None


def cell_id(scenario: str, controlled_vehicles: int = 1, options: dict[str, Any] | None = None) -> str:
    """The cell id of a scenario, its controlled vehicles and its options (``mabench.evaluation.suites.parse_cell`` reads it):
    ``("intersection-hard", 4, {"spawn_probability": 0.45})`` -> ``"intersection-hard@4[spawn_probability=0.45]"``."""
    cell = scenario if controlled_vehicles == 1 else f"{scenario}@{controlled_vehicles}"
    if options:
        cell += "[" + ",".join(f"{k}={_cell_value(v)}" for k, v in options.items()) + "]"
    return cell


def _cell_value(value: Any) -> str:
    """A value as a cell id writes it: a tuple or list in parentheses, without spaces
    (``(0.2,0.4)``; one value ``(0.2,)``), so that its commas do not split the options."""
    if isinstance(value, (tuple, list)):
        inner = ",".join(str(v) for v in value)
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    return str(value)


def split_top_level(text: str, sep: str = ",") -> list[str]:
    """``text`` split at each ``sep`` outside parentheses and brackets:
    ``"a=(1,2),b=3"`` -> ``["a=(1,2)", "b=3"]``."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth = max(depth - 1, 0)
        elif ch == sep and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return parts
