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
from collections.abc import Callable, Collection
from dataclasses import dataclass
from importlib import metadata
from typing import TYPE_CHECKING, Any

from mabench.errors import MabenchError, UnknownNameError

if TYPE_CHECKING:
    from mabench.scenarios.base import Scenario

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

    def load(self) -> type[Scenario]:
        return _load(self.target, f"scenario {self.id!r}", self.distribution)

    @property
    def description(self) -> str:
        cls = self.load()
        return cls.describe(self.density)

    @property
    def package(self) -> str:
        """The distribution that registered it and its version (recorded in run results)."""
        return _package(self.distribution)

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
        factory = _load(self.target, f"agent {self.name!r}", self.distribution)
        if not callable(factory):
            raise MabenchError(
                f"agent {self.name!r} (from {self.distribution}): {self.target!r} is a {type(factory).__name__}, not a "
                f"factory; expected a callable factory(observation_space, action_space, **options)"
            )
        return factory

    @property
    def description(self) -> str:
        doc = (getattr(self.load(), "__doc__", None) or "").strip()
        return doc.splitlines()[0] if doc else ""

    @property
    def package(self) -> str:
        """The distribution that registered it and its installed version, e.g. ``"my-agent 0.2.1"``
        (recorded in run results, so runs of two versions of an agent can be told apart)."""
        return _package(self.distribution)


def _package(distribution: str) -> str:
    try:
        return f"{distribution} {metadata.version(distribution)}"
    except (metadata.PackageNotFoundError, ValueError):
        return distribution


def _load(target: str, what: str, dist: str) -> Any:
    module_name, colon, attr = target.partition(":")
    if not colon or not attr:
        raise MabenchError(
            f"{what} (from {dist}): its entry point is {target!r}; expected 'module:attribute', "
            f"e.g. 'my_package.agent:make_agent'"
        )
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
    obj = module
    path: list[str] = []
    for part in attr.split("."):
        if not hasattr(obj, part):
            import difflib

            close = difflib.get_close_matches(part, [n for n in dir(obj) if not n.startswith("__")], n=3)
            prefix = f"{module_name}:" + "".join(p + "." for p in path)
            hint = f"; did you mean {', '.join(repr(prefix + c) for c in close)}?" if close else ""
            raise MabenchError(f"{what} (from {dist}): {target!r} does not exist{hint}")
        obj = getattr(obj, part)
        path.append(part)
    return obj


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
            _check_scenario_class(cls, ep.name, ep.value, dist)
        except MabenchError as exc:
            broken[ep.name] = str(exc)  # a broken plugin must not break mabench; `mabench list` reports it
            continue
        densities = list(cls.densities)
        for density in densities:
            sid = ep.name if densities == ["default"] else f"{ep.name}-{density}"
            specs.setdefault(sid, ScenarioSpec(sid, ep.name, density, ep.value, dist))
    return specs, broken


def _check_scenario_class(cls: Any, name: str, target: str, dist: str) -> None:
    from mabench.scenarios.base import Scenario

    what = f"scenario family {name!r} (from {dist})"
    if not (isinstance(cls, type) and issubclass(cls, Scenario)):
        raise MabenchError(f"{what}: {target!r} is {cls!r}; expected a subclass of mabench.scenarios.Scenario")
    problem = cls.contract_problem(name)
    if problem:
        raise MabenchError(f"{what}: {problem}")


@functools.cache
def agent_specs() -> dict[str, AgentSpec]:
    """All agent names found (built-ins first)."""
    specs: dict[str, AgentSpec] = {}
    for ep, dist in _agent_entry_points():
        specs.setdefault(ep.name, AgentSpec(ep.name, ep.value, dist))
    return specs


def _agent_entry_points():
    return sorted(_entry_points(AGENT_GROUP), key=lambda e: (e[1] != "mabench", e[1], e[0].name))


def agent_name_clashes() -> dict[str, list[str]]:
    """``{name: [distributions whose entry point of that name is ignored]}``: a name registered
    twice is the built-in's (or the alphabetically first distribution's), and the others are
    shadowed; ``mabench list`` and ``mabench run`` say so."""
    specs = agent_specs()
    out: dict[str, list[str]] = {}
    for ep, dist in _agent_entry_points():
        if ep.name in specs and specs[ep.name].distribution != dist:
            out.setdefault(ep.name, []).append(dist)
    return out


def refresh() -> None:
    """Forget discovered entry points (after installing a plugin in a running process)."""
    scenario_specs.cache_clear()
    _discover_scenarios.cache_clear()
    agent_specs.cache_clear()
    importlib.invalidate_caches()


def scenario_spec(scenario_id: str) -> ScenarioSpec:
    specs = scenario_specs()
    if not isinstance(scenario_id, str) or scenario_id not in specs:
        broken = scenario_plugin_errors()
        family = next((f for f in broken if isinstance(scenario_id, str) and _of_family(scenario_id, f)), None)
        if family is not None:  # registered, but its plugin could not be loaded: say why
            raise MabenchError(f"scenario {scenario_id!r} is not available: {broken[family]}")
        raise _unknown("scenario", scenario_id, specs, SCENARIO_GROUP)
    return specs[scenario_id]


def agent_spec(name: str) -> AgentSpec:
    specs = agent_specs()
    if not isinstance(name, str) or name not in specs:
        raise _unknown("agent", name, specs, AGENT_GROUP)
    return specs[name]


def _unknown(kind: str, name: Any, specs: dict, group: str) -> UnknownNameError:
    """An unknown name; if a package registered it in a misspelt entry-point group, the error says so."""
    error = UnknownNameError(kind, name, specs)
    if isinstance(name, str):
        kinds: dict[str, tuple[str, Callable[[], dict[str, Any]]]] = {
            "scenario": ("agent", agent_specs),
            "agent": ("scenario", scenario_specs),
        }
        other_kind = kinds[kind]
        if name in other_kind[1]():  # e.g. --scenario mpc: the two flags swapped
            error.args = (
                f"{error.args[0]} ({name!r} is {'an' if other_kind[0] == 'agent' else 'a'} {other_kind[0]}.)",
            )
            return error
        groups: Collection[str]
        try:
            groups = metadata.entry_points().groups
        except Exception:  # noqa: BLE001 -- only a hint
            groups = ()
        for other in sorted(groups):
            if other not in (SCENARIO_GROUP, AGENT_GROUP) and other.replace("_", ".").startswith("mabench"):
                found = [ep.name for ep in metadata.entry_points(group=other)]
                found = [f for f in found if (_of_family(name, f) if kind == "scenario" else f == name)]
                if found:
                    error.args = (f"{error.args[0]} A package registers {found[0]!r} in the entry-point group "
                                  f"{other!r}; the group is {group!r}.",)  # fmt: skip
                    break
    return error


def _of_family(scenario_id: str, family: str) -> bool:
    """Whether ``scenario_id`` is an id of ``family`` (``family`` or ``family-<density>``)."""
    return scenario_id == family or scenario_id.startswith(family + "-")
