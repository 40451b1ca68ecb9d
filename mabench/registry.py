"""Discovery of scenarios and agents through Python entry points.

Two entry-point groups, read lazily on first use (never at import time, following
Gymnasium 1.0) and only once:

- ``mabench.scenarios``: ``family = "package.module:ScenarioClass"``; the class subclasses
  :class:`mabench.scenarios.base.Scenario` and lists its densities, giving ids
  ``<family>-<density>`` (or just ``<family>`` if it has a single ``"default"`` density).
- ``mabench.agents``: ``name = "package.module:factory"``; the factory is
  ``factory(observation_space, action_space, **options) -> agent``.

The built-ins are registered the same way, by mabench's own ``pyproject.toml``.
"""

from __future__ import annotations

import functools
import importlib
from dataclasses import dataclass
from importlib import metadata
from typing import Any

from mabench.errors import MabenchError, UnknownNameError

SCENARIO_GROUP = "mabench.scenarios"
AGENT_GROUP = "mabench.agents"


@dataclass(frozen=True)
class ScenarioSpec:
    """One registered scenario id."""

    id: str  #: e.g. ``"intersection-hard"``
    family: str  #: entry-point name, e.g. ``"intersection"``
    density: str  #: key into the class's ``densities``
    target: str  #: ``"module:Class"``
    distribution: str  #: the installed distribution that registered it

    def load(self) -> type:
        return _load(self.target, f"scenario {self.id!r}", self.distribution)

    @property
    def description(self) -> str:
        cls = self.load()
        return cls.describe(self.density)

    def config(self, **options: Any):
        """The scenario's validated config with ``options`` (without building a road)."""
        cls = self.load()
        return cls.Config.build({**cls.densities[self.density], **options}, self.id)


@dataclass(frozen=True)
class AgentSpec:
    """One registered agent factory."""

    name: str
    target: str
    distribution: str

    def load(self):
        return _load(self.target, f"agent {self.name!r}", self.distribution)

    @property
    def description(self) -> str:
        doc = (getattr(self.load(), "__doc__", None) or "").strip()
        return doc.splitlines()[0] if doc else ""

    @property
    def package(self) -> str:
        """The distribution that registered it and its installed version, e.g. ``"my-agent 0.2.1"``
        (recorded in run results, so runs of two versions of an agent can be told apart)."""
        from importlib import metadata

        try:
            return f"{self.distribution} {metadata.version(self.distribution)}"
        except (metadata.PackageNotFoundError, ValueError):
            return self.distribution


def _load(target: str, what: str, dist: str) -> Any:
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise MabenchError(
            f"{what} (from {dist}) could not be imported: {exc}. "
            f"Is the package that provides it (and its extras) installed?"
        ) from exc
    except Exception as exc:  # noqa: BLE001 -- a plugin module that fails while importing (not a user's mistake here)
        raise MabenchError(
            f"{what} (from {dist}) could not be imported: its module {module_name!r} raised {type(exc).__name__}: {exc}"
        ) from exc
    try:
        return functools.reduce(getattr, attr.split("."), module)
    except AttributeError as exc:
        raise MabenchError(f"{what} (from {dist}): {target!r} does not exist") from exc


def _entry_points(group: str):
    for ep in metadata.entry_points(group=group):
        dist = ep.dist.name if ep.dist is not None else "?"
        yield ep, dist


@functools.cache
def scenario_specs() -> dict[str, ScenarioSpec]:
    """All scenario ids found, in registration order (built-ins first)."""
    return _discover_scenarios()[0]


def scenario_plugin_errors() -> dict[str, str]:
    """Scenario families whose entry point could not be loaded: ``{family: error}``
    (``mabench list`` prints them; their ids are not registered)."""
    return _discover_scenarios()[1]


@functools.cache
def _discover_scenarios() -> tuple[dict[str, ScenarioSpec], dict[str, str]]:
    specs: dict[str, ScenarioSpec] = {}
    broken: dict[str, str] = {}
    eps = sorted(_entry_points(SCENARIO_GROUP), key=lambda e: (e[1] != "mabench", e[1], e[0].name))
    for ep, dist in eps:
        try:
            cls = _load(ep.value, f"scenario family {ep.name!r}", dist)
        except MabenchError as exc:
            broken[ep.name] = str(exc)  # a broken plugin must not break mabench; `mabench list` reports it
            continue
        densities = list(getattr(cls, "densities", {"default": {}}))
        for density in densities:
            sid = ep.name if densities == ["default"] else f"{ep.name}-{density}"
            specs.setdefault(sid, ScenarioSpec(sid, ep.name, density, ep.value, dist))
    return specs, broken


@functools.cache
def agent_specs() -> dict[str, AgentSpec]:
    """All agent names found (built-ins first)."""
    specs: dict[str, AgentSpec] = {}
    eps = sorted(_entry_points(AGENT_GROUP), key=lambda e: (e[1] != "mabench", e[1], e[0].name))
    for ep, dist in eps:
        specs.setdefault(ep.name, AgentSpec(ep.name, ep.value, dist))
    return specs


def refresh() -> None:
    """Forget discovered entry points (after installing a plugin in a running process)."""
    scenario_specs.cache_clear()
    _discover_scenarios.cache_clear()
    agent_specs.cache_clear()
    importlib.invalidate_caches()


def scenario_spec(scenario_id: str) -> ScenarioSpec:
    specs = scenario_specs()
    if not isinstance(scenario_id, str) or scenario_id not in specs:
        raise UnknownNameError("scenario", scenario_id, specs)
    return specs[scenario_id]


def agent_spec(name: str) -> AgentSpec:
    specs = agent_specs()
    if not isinstance(name, str) or name not in specs:
        raise UnknownNameError("agent", name, specs)
    return specs[name]
