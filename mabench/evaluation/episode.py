"""One seeded episode: the run specification and the episode runner every command shares.

Episode ``seed`` resets the scenario and every agent with ``seed``, so its outcome depends on
the seed only, never on the process that ran it or on the episodes run before it. Agent
compute time is measured around the ego's ``act`` only.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mabench.errors import MabenchError
from mabench.scenarios.base import REWARD_TERMS

#: driving-quality metrics of an episode record (``quality``), see :func:`driving_quality`
QUALITY_METRICS = (
    "mean_speed",
    "mean_abs_jerk",
    "max_abs_jerk",
    "mean_abs_lat_acc",
    "max_abs_lat_acc",
    "min_distance",
    "time_to_success_s",
)


def driving_quality(track: np.ndarray, dt: float, success_steps: int | None) -> dict[str, float | None]:
    """Comfort and safety margins of the ego's episode from its (T + 1, 3) per-control-step
    ``[speed m/s, heading rad, distance to the nearest other vehicle m]`` (the reset first):
    mean speed; longitudinal jerk (second difference of the speed) and lateral acceleration
    (speed x yaw rate) as mean and max of their absolute values; the minimum centre distance to
    another vehicle (None if none was ever within the perception radius); the time to success
    [s] (None unless it succeeded). Differences are over the control period ``dt``."""
    v, h, near = track[:, 0], track[:, 1], track[:, 2]
    acc = np.diff(v) / dt
    jerk = np.abs(np.diff(acc) / dt)
    yaw_rate = np.arctan2(np.sin(np.diff(h)), np.cos(np.diff(h))) / dt
    lat = np.abs(v[1:] * yaw_rate)

    def stat(x, f):
        return float(f(x)) if x.size else None

    nearest = float(near.min()) if near.size and np.isfinite(near.min()) else None
    return {
        "mean_speed": stat(v[1:], np.mean),
        "mean_abs_jerk": stat(jerk, np.mean),
        "max_abs_jerk": stat(jerk, np.max),
        "mean_abs_lat_acc": stat(lat, np.mean),
        "max_abs_lat_acc": stat(lat, np.max),
        "min_distance": nearest,
        "time_to_success_s": None if success_steps is None else success_steps * dt,
    }


#: the most episodes one run takes (10 million would take months on one machine)
MAX_EPISODES = 10_000_000


@dataclass(frozen=True)
class RunSpec:
    """What to run. ``traffic_agent`` drives agents other than the ego (default: ``agent``), with
    ``traffic_options`` (default: ``agent_options`` when it is ``agent``, else none)."""

    agent: str
    scenario: str
    episodes: int = 100
    seed: int = 0
    controlled_vehicles: int = 1
    traffic_agent: str | None = None
    agent_options: dict[str, Any] = field(default_factory=dict)
    traffic_options: dict[str, Any] = field(default_factory=dict)
    scenario_options: dict[str, Any] = field(default_factory=dict)

    def effective_traffic_options(self) -> dict[str, Any]:
        """The traffic agents' options: ``traffic_options`` if any; else the ego's
        ``agent_options`` when the traffic agents are the ego's agent; else none."""
        if self.traffic_options:
            return dict(self.traffic_options)
        return dict(self.agent_options) if (self.traffic_agent or self.agent) == self.agent else {}

    def validate(self) -> None:
        """Check names and options by making the scenario and agents once (before any episode)."""
        if isinstance(self.episodes, bool) or not isinstance(self.episodes, int) or self.episodes < 1:
            raise MabenchError(f"episodes must be a positive integer, got {self.episodes!r}")
        if self.episodes > MAX_EPISODES:
            raise MabenchError(
                f"episodes must be at most {MAX_EPISODES:,} in one run (split larger ones by --seed), "
                f"got {self.episodes:,}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise MabenchError(f"seed must be an integer >= 0 (episode i uses seed + i), got {self.seed!r}")
        if (
            isinstance(self.controlled_vehicles, bool)
            or not isinstance(self.controlled_vehicles, int)
            or self.controlled_vehicles < 1
        ):
            raise MabenchError(f"controlled_vehicles must be a positive integer, got {self.controlled_vehicles!r}")
        if "controlled_vehicles" in self.scenario_options:
            raise MabenchError(
                "controlled_vehicles is set by --controlled-vehicles K, not as a scenario option "
                f"(got controlled_vehicles={self.scenario_options['controlled_vehicles']!r})."
            )
        if self.traffic_agent is not None:
            from mabench import registry

            registry.agent_spec(self.traffic_agent)  # an unknown name fails whatever K is
            if self.controlled_vehicles == 1:
                raise MabenchError(
                    f"--traffic-agent {self.traffic_agent!r} drives the K-1 other controlled cars, and with "
                    "--controlled-vehicles 1 there are none: add --controlled-vehicles K (K > 1)"
                )
        if self.traffic_options and self.controlled_vehicles == 1:
            raise MabenchError(
                "--traffic-option is for the K-1 other controlled cars, and with --controlled-vehicles 1 there are "
                "none: add --controlled-vehicles K (K > 1)"
            )
        EpisodeRunner(self)


class _ResetError(Exception):
    """An agent's ``reset`` raised (the episode is recorded as ``error``, as for ``act``)."""


class _ScenarioError(Exception):
    """The scenario's ``step`` raised something other than a :class:`MabenchError` (recorded as an
    ``error`` that names the scenario, not the agent)."""


def _interruption_in(exc: BaseException | None) -> bool:
    """``exc`` wraps a KeyboardInterrupt (e.g. numba's or a C extension's SystemError "returned a
    result with an exception set" when a signal's handler raised while it ran)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


class EpisodeRunner:
    """One process's scenario and agents, built once and reused for every episode.

    ``episode(seed)`` runs one seeded episode and returns its record; ``mabench run``, the
    leaderboard and ``mabench render`` (through ``on_step``) all run episodes through it.
    """

    def __init__(self, spec: RunSpec):
        import mabench

        self.spec = spec
        self.env = mabench.make(spec.scenario, controlled_vehicles=spec.controlled_vehicles, **spec.scenario_options)
        obs_space, act_space = self.env.observation_space("ego"), self.env.action_space("ego")
        self.agents = {"ego": mabench.make_agent(spec.agent, obs_space, act_space, **spec.agent_options)}
        traffic_name = spec.traffic_agent or spec.agent
        traffic_options = spec.effective_traffic_options()
        for agent_id in self.env.possible_agents[1:]:
            try:
                self.agents[agent_id] = mabench.make_agent(
                    traffic_name,
                    self.env.observation_space(agent_id),
                    self.env.action_space(agent_id),
                    **traffic_options,
                )
            except MabenchError as exc:
                given = "--traffic-option" if spec.traffic_options else "the --agent-option values"
                raise MabenchError(f"traffic agent {traffic_name!r} (with {given}): {exc}") from None

    _observation_checked = False

    def _check_observation_structure(self, observations) -> None:
        """The first reset's observations have the keys, shapes and dtypes the scenario's spaces declare
        (a scenario's mistake there would otherwise reach every agent unnoticed; the full contract,
        ranges included, is ``mabench.testing.check_observation``)."""
        env = self.env
        for agent, observation in observations.items():
            space = env.observation_space(agent)
            problem = None
            if not isinstance(observation, dict) or set(observation) != set(space.spaces):
                got = sorted(observation) if isinstance(observation, dict) else type(observation).__name__
                problem = f"keys {got}, expected {sorted(space.spaces)}"
            else:
                for key, sub in space.spaces.items():
                    value = np.asarray(observation[key])
                    if value.shape != sub.shape or value.dtype != sub.dtype:
                        problem = (
                            f"{key} has shape {value.shape} and dtype {value.dtype}, expected {sub.shape} {sub.dtype}"
                        )
                        break
            if problem:
                raise MabenchError(
                    f"scenario {env.scenario_id!r}: the observation of {agent!r} breaks its observation space: {problem} "
                    f"(mabench.testing.check_scenario checks the whole contract)"
                )

    def episode(self, seed: int, on_step=None) -> dict[str, Any]:
        """Run episode ``seed``; ``on_step(env, agents)`` (if given) is called after the reset
        and after every step (``mabench render`` draws frames with it)."""
        env, agents = self.env, self.agents
        failures0 = {a: getattr(ag, "solver_failures", 0) for a, ag in agents.items()}
        try:
            obs, infos = env.reset(seed=seed)
        except MabenchError:
            raise
        except Exception as exc:  # a scenario's bug: no episode can run, so the run stops with it
            if _interruption_in(exc):
                raise KeyboardInterrupt(str(exc)) from exc
            raise MabenchError(
                f"scenario {env.scenario_id!r}: {type(env).__name__}.reset(seed={seed}) raised {type(exc).__name__}: {exc}"
            ) from exc
        if not self._observation_checked:
            self._check_observation_structure(obs)
            self._observation_checked = True
        times: list[float] = []
        record: dict[str, Any] = {"seed": seed, "outcome": None, "steps": 0, "return": 0.0}
        # the uncontrolled cars the reset placed (merge: fewer fit as K grows; intersection: more spawn later)
        record["traffic_at_start"] = len(env.world.road.vehicles) - len(env.vehicles)
        cars: dict[str, dict[str, Any]] = {}
        ego = env.vehicles["ego"]
        track = [(float(ego.speed), float(ego.heading), float(env._progress["ego"][2]))]  # the ego, per control step
        try:
            for agent_id, agent in agents.items():
                try:
                    agent.reset(agent_id, seed)
                except Exception as exc:  # noqa: BLE001 -- recorded below, as a failing act is
                    raise _ResetError(f"{agent_id!r}'s reset: {type(exc).__name__}: {exc}") from exc
            if on_step is not None:
                on_step(env, agents)
            while env.agents:
                actions = {}
                for agent_id in env.agents:
                    t0 = time.perf_counter()
                    actions[agent_id] = agents[agent_id].act(obs[agent_id])
                    if agent_id == "ego":
                        times.append((time.perf_counter() - t0) * 1e3)
                ego_live = "ego" in actions
                try:
                    obs, rewards, terms, truncs, infos = env.step(actions)
                except MabenchError:
                    raise
                except Exception as exc:  # not the agents' doing: said so in the record
                    if _interruption_in(exc):
                        raise
                    raise _ScenarioError(
                        f"scenario error: {type(env).__name__}.step raised {type(exc).__name__}: {exc}"
                    ) from exc
                if ego_live:
                    track.append((float(ego.speed), float(ego.heading), float(env._progress["ego"][2])))
                if on_step is not None:
                    on_step(env, agents)
                for agent_id, info in infos.items():
                    if info.get("outcome"):
                        if agent_id == "ego":
                            record.update(outcome=info["outcome"], steps=info["step"], **{"return": info["return"]})
                        cars[agent_id] = {
                            "outcome": info["outcome"],
                            "steps": info["step"],
                            "return": float(info["return"]),
                            "speed": info.get("speed"),
                        }
                        if "collided_with" in info:
                            cars[agent_id]["collided_with"] = info["collided_with"]
        except MabenchError as exc:  # e.g. an agent returned a NaN action
            record.update(outcome="error", error=str(exc), steps=env.t)
        except _ScenarioError as exc:
            record.update(outcome="error", error=str(exc), steps=env.t)
            record["traceback"] = "".join(traceback.format_exception(exc.__cause__, limit=-4))
        except _ResetError as exc:
            if _interruption_in(exc):
                raise KeyboardInterrupt(str(exc)) from exc
            record.update(outcome="error", error=str(exc), steps=env.t)
            record["traceback"] = "".join(traceback.format_exception(exc.__cause__, limit=4))
        except SystemExit as exc:  # sys.exit() in an agent's code ended the whole run silently
            record.update(
                outcome="error",
                error=f"SystemExit({exc.code!r}) during the episode: an agent (or the scenario) called sys.exit()",
                steps=env.t,
            )
            record["traceback"] = traceback.format_exc(limit=4)
        except Exception as exc:  # noqa: BLE001 -- an agent's bug must not stop the run
            if _interruption_in(exc):  # Ctrl-C / a kill inside compiled code comes back wrapped
                raise KeyboardInterrupt(str(exc)) from exc
            record.update(outcome="error", error=f"{type(exc).__name__}: {exc}", steps=env.t)
            record["traceback"] = traceback.format_exc(limit=4)
        if record["outcome"] != "error" and record["outcome"] is None:
            record["outcome"] = "error"
            record["error"] = "episode ended without an outcome for the ego"
        record["return"] = (
            float(env.returns.get("ego", 0.0)) if record["outcome"] == "error" else float(record["return"])
        )
        if len(env.possible_agents) > 1:
            # every controlled car, the ego included (mabench.evaluation.marl); cars still
            # driving when an episode failed are marked "error"
            record["agents"] = {
                a: cars.get(a)
                or {"outcome": "error", "steps": env.t, "return": float(env.returns.get(a, 0.0)), "speed": None}
                for a in env.possible_agents
            }
        record["quality"] = driving_quality(
            np.asarray(track),
            1.0 / env.config.policy_frequency,
            record["steps"] if record["outcome"] == "success" else None,
        )
        record["reward_terms"] = {k: float(v) for k, v in zip(REWARD_TERMS, env.reward_sums["ego"])}
        failures = {a: getattr(ag, "solver_failures", 0) - failures0[a] for a, ag in agents.items()}
        if hasattr(agents["ego"], "solver_failures"):
            record["solver_failures"] = int(failures["ego"])
        record["_times"] = times
        return record
