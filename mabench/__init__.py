"""mabench: a multi-agent benchmark for automated driving in dense traffic.

>>> import mabench
>>> env = mabench.make("merge-hard")            # a PettingZoo ParallelEnv
>>> obs, infos = env.reset(seed=0)
>>> obs["ego"]["state"]                          # [x, y, heading, speed] on the on-ramp
"""

from __future__ import annotations

import warnings
from typing import Any

__version__ = "0.1.0"

from mabench.errors import MabenchError, UnknownNameError  # noqa: E402


def make(scenario_id: str, **options: Any):
    """Make the PettingZoo ``ParallelEnv`` of a registered scenario id.

    :param scenario_id: e.g. ``"intersection-hard"`` (see :func:`list_scenarios`)
    :param options: ``controlled_vehicles``, ``render_mode`` and any documented parameter
        of the scenario's ``Config`` (e.g. ``spawn_probability``, ``episode_steps``).
    """
    from mabench import registry

    spec = registry.scenario_spec(scenario_id)
    if "density" in options:
        from mabench.errors import MabenchError

        raise MabenchError(
            f"the density is part of the scenario id ({scenario_id!r} is {spec.density!r}): "
            f"make e.g. {scenario_id.rsplit('-', 1)[0] + '-' + str(options['density'])!r} instead of passing density"
        )
    return spec.load()(density=spec.density, **options)


def list_scenarios() -> dict[str, str]:
    """``{scenario_id: one-line description}`` of every registered scenario."""
    from mabench import registry

    return {sid: spec.description for sid, spec in registry.scenario_specs().items()}


def list_agents() -> dict[str, str]:
    """``{agent_name: one-line description}`` of every registered agent."""
    from mabench import registry

    out = {}
    for name, spec in registry.agent_specs().items():
        try:
            out[name] = spec.description
        except MabenchError as exc:  # one broken plugin does not hide the others
            out[name] = f"(cannot load: {exc})"
    return out


_WARNED_CLASHES: set[str] = set()  #: agent names whose clash was already reported in this process


def make_agent(name: str, observation_space, action_space, **options: Any):
    """Make a registered agent: ``factory(observation_space, action_space, **options)``."""
    import inspect

    from mabench import registry

    spec = registry.agent_spec(name)
    clash = registry.agent_name_clashes().get(name)
    if clash and name not in _WARNED_CLASHES:
        _WARNED_CLASHES.add(name)
        warnings.warn(
            f"agent {name!r} is registered by {spec.distribution} and by {', '.join(clash)}: "
            f"{spec.distribution}'s is used (give the other entry point another name)",
            stacklevel=2,
        )
    factory = spec.load()
    try:
        inspect.signature(factory).bind_partial(observation_space, action_space)
    except TypeError:
        raise MabenchError(
            f"agent {name!r}: its factory {getattr(factory, '__name__', factory)}{inspect.signature(factory)} cannot be "
            f"called as factory(observation_space, action_space, **options)"
        ) from None
    except ValueError:  # not introspectable: called as it is
        pass
    try:
        agent = factory(observation_space, action_space, **options)
    except MabenchError:
        raise
    except (TypeError, ValueError) as exc:
        # A factory rejects bad options with TypeError/ValueError (its message names them).
        raise MabenchError(f"agent {name!r}: {exc}{_raised_outside_mabench(exc)}") from exc
    except Exception as exc:  # e.g. a plugin's missing weights file: one clear error, not a traceback
        raise MabenchError(
            f"agent {name!r} could not be built: {type(exc).__name__}: {exc}{_raised_outside_mabench(exc)}"
        ) from exc
    _check_protocol(name, agent)
    return agent


def _raised_outside_mabench(exc: BaseException) -> str:
    """`` (raised at file:line)`` when the exception's innermost frame is not mabench's own code (a
    plugin's bug), else ''."""
    import os
    import traceback

    frames = traceback.extract_tb(exc.__traceback__)
    if not frames:
        return ""
    last = frames[-1]
    here = os.path.dirname(os.path.abspath(__file__))
    if os.path.abspath(last.filename).startswith(here + os.sep):
        return ""
    return f" (raised at {last.filename}:{last.lineno})"


#: the agent protocol (``mabench.agents.base``): each method and an example of the call the runner makes
_PROTOCOL: dict[str, tuple[str, tuple[Any, ...]]] = {
    "reset": ("reset(agent_id, seed=None)", ("ego", 0)),
    "act": ("act(observation)", ({},)),
}


def _check_protocol(name: str, agent: Any) -> None:
    """The factory's product has ``reset`` and ``act`` callable the way the runner calls them
    (checked once, before any episode, so a protocol mistake is one clear error)."""
    import inspect

    expected = " and ".join(call for call, _ in _PROTOCOL.values())
    missing = [m for m in _PROTOCOL if not callable(getattr(agent, m, None))]
    if missing:
        raise MabenchError(
            f"agent {name!r}: its factory returned {type(agent).__name__!r}, which has no "
            f"{' and no '.join(m + '()' for m in missing)}; expected an object with {expected} (mabench.agents.base)"
        )
    for method, (call, example) in _PROTOCOL.items():
        try:
            signature = inspect.signature(getattr(agent, method))
        except (TypeError, ValueError):  # not introspectable (e.g. a C extension): called as it is
            continue
        try:
            signature.bind(*example)
        except TypeError:
            raise MabenchError(
                f"agent {name!r}: its {method}{signature} cannot be called as {call}; expected an object with "
                f"{expected} (mabench.agents.base)"
            ) from None


__all__ = ["make", "list_scenarios", "list_agents", "make_agent", "MabenchError", "UnknownNameError", "__version__"]
