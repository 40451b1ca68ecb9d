"""Scenarios: highway-env roads and traffic as PettingZoo parallel environments.

See :mod:`mabench.scenarios.base` for the base class and how to write a scenario.
"""

from mabench.scenarios.base import ACTION_HIGH, ACTION_LOW, OUTCOMES, Scenario, World
from mabench.scenarios.config import ScenarioConfig, param

__all__ = ["Scenario", "World", "ScenarioConfig", "param", "ACTION_LOW", "ACTION_HIGH", "OUTCOMES"]
