"""Scenario parameters: typed, documented, validated dataclass fields.

Each scenario has a ``Config`` dataclass (a subclass of :class:`ScenarioConfig`); its densities
are sets of overrides, and ``mabench.make(id, **options)`` validates the options against it:
an unknown name lists the valid ones (with close matches), a wrong type or an out-of-range
value says what was expected and what was given.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from mabench.errors import MabenchError, UnknownNameError


def param(default: Any, doc: str, low: float | None = None, high: float | None = None, choices: tuple | None = None):
    """A documented config field with an optional closed range [low, high] or set of ``choices``."""
    return field(default=default, metadata={"doc": doc, "low": low, "high": high, "choices": choices})


def _fast_default() -> bool:
    """Default of ``ScenarioConfig.fast``: :func:`mabench.scenarios.fast.fast_default`."""
    # imported here: the config module stays free of highway-env imports
    from mabench.scenarios.fast import fast_default

    return fast_default()


@dataclass(frozen=True)
class ScenarioConfig:
    """Parameters every scenario has."""

    controlled_vehicles: int = param(1, "agents: 1 = ego only; k > 1 = ego plus k-1 traffic vehicles", 1, 8)
    episode_steps: int = param(130, "episode limit [control steps]", 1, 100_000)
    policy_frequency: int = param(10, "control frequency [Hz]", 1, 1000)
    simulation_frequency: int = param(30, "physics frequency [Hz], a multiple of policy_frequency", 1, 1000)
    v_max: float = param(15.0, "speed normalisation for features and reward [m/s]", 0.1, 100.0)
    perception_distance: float = param(100.0, "radius within which other vehicles are observed [m]", 1.0, 1000.0)
    observation_noise: float = param(
        0.0,
        "perception noise sigma in normalised units, seeded per episode (mabench.scenarios.observation.add_noise)",
        0.0,
        1.0,
    )
    # default_factory: True on a highway-env version fast.py was checked against, else False (with a
    # warning); an explicit fast=True is always honoured. See mabench.scenarios.fast.fast_default.
    fast: bool = field(
        default_factory=_fast_default,
        metadata={
            "doc": "use mabench's fast simulation paths (False: unmodified highway-env classes); "
            "default True, False on a highway-env version fast.py was not checked against"
        },
    )

    def __post_init__(self):
        if self.simulation_frequency % self.policy_frequency:
            raise MabenchError(
                "simulation_frequency must be a multiple of policy_frequency, "
                f"got {self.simulation_frequency} Hz and {self.policy_frequency} Hz"
            )

    @classmethod
    def build(cls, overrides: dict[str, Any], where: str) -> ScenarioConfig:
        """Validate ``overrides`` (user options) and return a config. ``where`` names the scenario."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for name, value in overrides.items():
            if name not in fields:
                raise UnknownNameError("option", name, fields, of=f"for {where}")
            f = fields[name]
            kind = (
                f.type
                if isinstance(f.type, type)
                else {"int": int, "float": float, "bool": bool, "str": str}.get(str(f.type), object)
            )
            overrides[name] = _check(
                where, name, value, kind, f.metadata.get("low"), f.metadata.get("high"), f.metadata.get("choices")
            )
        return cls(**overrides)


def _check(where: str, name: str, value: Any, kind: type, low, high, choices=None):
    from mabench.options import check_value

    return check_value(where, name, value, kind, low, high, choices)
