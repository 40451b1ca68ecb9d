"""Conformance checks for scenario and agent authors (mabench runs the same on its own).

>>> from mabench.testing import check_scenario, check_agent
>>> check_scenario("my-scenario-easy")            # PettingZoo API, seeding, observation contract
>>> check_agent("my_agent", "intersection-easy")  # protocol, action shape/bounds, determinism
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np


def _expect(condition, message: str) -> None:
    """An ``AssertionError`` with ``message`` unless ``condition`` holds (also under ``python -O``,
    which strips ``assert`` statements)."""
    if not condition:
        raise AssertionError(message)


def check_observation(env, agent: str, observation: dict[str, np.ndarray]) -> None:
    """The observation of ``agent`` has the documented fields, shapes and ranges."""
    space = env.observation_space(agent)
    _expect(set(observation) == set(space.spaces), f"observation keys {sorted(observation)} != {sorted(space.spaces)}")
    for key, sub in space.spaces.items():
        value = observation[key]
        _expect(value.shape == sub.shape, f"{key}: shape {value.shape}, expected {sub.shape}")
        _expect(value.dtype == sub.dtype, f"{key}: dtype {value.dtype}, expected {sub.dtype}")
        _expect(np.all(np.isfinite(value)), f"{key}: non-finite values")
        _expect(sub.contains(value), f"{key}: values outside the declared bounds")
    present = observation["neighbours"][:, 0].tolist()
    _expect(present == sorted(present, reverse=True), "present neighbours come first")
    spacing = np.linalg.norm(np.diff(observation["route"][:, :2], axis=0), axis=1)
    _expect(
        np.all(spacing <= 1.0 + 1e-6),
        f"route waypoints are at most 1 m apart, got {float(spacing.max()):.3f} m (after waypoint {int(spacing.argmax())})",
    )


def _first_difference(runs: list[np.ndarray], seed: int, episodes: int) -> str:
    """Where two runs of the same seeds first gave different actions (``check_agent``)."""
    n = min(len(runs[0]), len(runs[1]))
    differ = np.nonzero(~np.all(np.isclose(runs[0][:n], runs[1][:n]), axis=1))[0]
    where = (
        f"action {int(differ[0])} of the run: {runs[0][differ[0]].tolist()} against {runs[1][differ[0]].tolist()}"
        if len(differ)
        else f"the runs took {len(runs[0])} and {len(runs[1])} actions"
    )
    return f"same seeds must give the same actions (seeds {seed}..{seed + episodes - 1}, reset with each seed): {where}"


def supported_agent_counts(scenario_id, wanted: tuple[int, ...] = (1, 3)) -> list[int]:
    """The agent counts of ``wanted`` that the scenario supports (its ``max_controlled_vehicles``),
    and its maximum when that is below every wanted count above 1."""
    from mabench import registry

    cls = scenario_id if isinstance(scenario_id, type) else registry.scenario_spec(scenario_id).load()
    limit = int(getattr(cls, "max_controlled_vehicles", 8))
    counts = [k for k in wanted if k <= limit]
    return counts if any(k > 1 for k in counts) or limit == 1 else sorted(set(counts) | {limit})


def check_scenario(scenario_id: str, controlled_vehicles: int | None = None, cycles: int = 40, **options: Any) -> None:
    """PettingZoo ``parallel_api_test`` and ``parallel_seed_test``, plus the observation contract.

    ``controlled_vehicles``: one the scenario supports; by default each of
    :func:`supported_agent_counts` (1 and 3, or the scenario's ``max_controlled_vehicles``), so that
    a scenario that places fewer controlled cars than it declares fails here, not in a run."""
    from pettingzoo.test import parallel_api_test, parallel_seed_test

    import mabench

    if controlled_vehicles is None:
        for k in supported_agent_counts(scenario_id):
            check_scenario(scenario_id, k, cycles, **options)
        return

    def make():
        return mabench.make(scenario_id, controlled_vehicles=controlled_vehicles, **options)

    with warnings.catch_warnings():  # PettingZoo's test passes reset options, which a scenario ignores (and says so)
        warnings.filterwarnings("ignore", message=r"reset\(options=", category=UserWarning)
        parallel_api_test(make(), num_cycles=cycles)
        parallel_seed_test(make, num_cycles=cycles)
    env = make()
    obs, _ = env.reset(seed=1)
    for _t in range(cycles):
        for agent, o in obs.items():
            check_observation(env, agent, o)
        if not env.agents:
            break
        obs, *_ = env.step({a: np.zeros(2) for a in env.agents})


def check_agent(
    name: str, scenario_id: str = "intersection-easy", episodes: int = 2, seed: int = 0, **options: Any
) -> None:
    """An agent follows the protocol (``reset`` and ``act`` callable as the runner calls them: else a
    :class:`mabench.MabenchError` from :func:`mabench.make_agent`), returns finite in-bound actions
    and is deterministic per seed (else an ``AssertionError`` that says what was wrong)."""
    import mabench

    env = mabench.make(scenario_id)
    agent = mabench.make_agent(name, env.observation_space("ego"), env.action_space("ego"), **options)
    runs = []
    for _ in range(2):
        actions = []
        for ep in range(episodes):
            obs, _ = env.reset(seed=seed + ep)
            agent.reset("ego", seed + ep)
            while env.agents:
                raw = agent.act(obs["ego"])
                try:
                    action = np.asarray(raw, dtype=float)
                except (TypeError, ValueError):
                    raise AssertionError(
                        f"act returned {raw!r}; expected 2 numbers [acceleration m/s^2, steering rad]"
                    ) from None
                _expect(action.shape == (2,), f"action shape {action.shape}, expected (2,)")
                _expect(
                    np.all(np.isfinite(action)),
                    f"non-finite action {action.tolist()} (seed {seed + ep}, step {env.t})",
                )
                space = env.action_space("ego")
                _expect(
                    np.all(action >= space.low) and np.all(action <= space.high),
                    f"action {action.tolist()} outside the action space [{space.low.tolist()}, {space.high.tolist()}]",
                )
                actions.append(action)
                obs, *_ = env.step({"ego": action})
        runs.append(np.array(actions))
    _expect(runs[0].shape == runs[1].shape and np.allclose(runs[0], runs[1]), _first_difference(runs, seed, episodes))
