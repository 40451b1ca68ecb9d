"""The agent protocol (README, "Submitting an agent").

An agent is anything with::

    reset(agent_id: str, seed: int | None = None) -> None
    act(observation: dict[str, np.ndarray]) -> np.ndarray   # [acceleration m/s^2, steering rad]

made by a factory ``factory(observation_space, action_space, **options) -> agent`` that an
entry point in the group ``mabench.agents`` names. An action outside the action space is clipped
to it by the scenario (``mabench run`` goes on); ``mabench.testing.check_agent`` refuses one, so
that an agent's plan and what the car does stay the same. The runner sees only this protocol. Optional
attributes the runner reports when present: ``solver_failures`` (int) and ``last_plan``
((n, >=2) array of planned positions, drawn by ``mabench render``).
"""

from __future__ import annotations

import os
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Agent(Protocol):
    def reset(self, agent_id: str, seed: int | None = None) -> None: ...

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray: ...


def check_options(name: str, options: dict[str, Any], valid: dict[str, type]) -> dict[str, Any]:
    """Validate agent options against ``{name: type}`` (``mabench.options``): unknown names list
    the valid ones with a close match; numbers must be finite and of the type (an int is a
    valid float); bools accept true/false, yes/no, on/off, 1/0."""
    from mabench.options import check_names, check_value

    check_names("option", options, valid, of=f"for agent {name!r}")
    out = {}
    for key, value in options.items():
        kind = valid[key]
        if kind is str and isinstance(value, (os.PathLike, int, float)) and not isinstance(value, bool):
            value = (
                os.fspath(value) if isinstance(value, os.PathLike) else str(value)
            )  # e.g. checkpoint=123 from the CLI
        out[key] = check_value(f"agent {name!r}", key, value, kind) if kind in (bool, int, float, str) else kind(value)
    return out
