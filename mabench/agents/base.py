"""The agent protocol (SPEC section 3).

An agent is anything with::

    reset(agent_id: str, seed: int | None = None) -> None
    act(observation: dict[str, np.ndarray]) -> np.ndarray   # [acceleration m/s^2, steering rad]

made by a factory ``factory(observation_space, action_space, **options) -> agent`` that an
entry point in the group ``mabench.agents`` names. The runner sees only this protocol. Optional
attributes the runner reports when present: ``solver_failures`` (int) and ``last_plan``
((n, >=2) array of planned positions, drawn by ``mabench render``).
"""
from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from mabench.errors import MabenchError


@runtime_checkable
class Agent(Protocol):
    def reset(self, agent_id: str, seed: int | None = None) -> None: ...

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray: ...


def check_options(name: str, options: dict[str, Any], valid: dict[str, type]) -> dict[str, Any]:
    """Validate agent options against ``{name: type}``; unknown names list the valid ones."""
    from mabench.errors import UnknownNameError

    out = {}
    for key, value in options.items():
        if key not in valid:
            raise UnknownNameError(f"option for agent {name!r}", key, valid)
        kind = valid[key]
        try:
            out[key] = kind(value) if kind is not bool or isinstance(value, bool) else _bool(value)
        except (TypeError, ValueError):
            raise MabenchError(f"agent {name!r}: option {key!r} expects {kind.__name__}, got {value!r}") from None
    return out


def _bool(value: Any) -> bool:
    if str(value).lower() in ("1", "true", "yes", "on"):
        return True
    if str(value).lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError(value)
