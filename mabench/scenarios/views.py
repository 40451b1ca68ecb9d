"""Views of a scenario for training code.

- :class:`EgoEnv`: a single-agent ``gymnasium.Env`` of the ego (passes
  ``gymnasium.utils.env_checker.check_env``); other agents, if any, are driven by a
  ``traffic_agent`` (an agent object, default: brake and hold the lane's heading).
- :func:`vector_env`: the ParallelEnv as SuperSuit's ``pettingzoo_env_to_vec_env_v1`` vector
  env (one slot per agent, parameter sharing). With several agents, finished agents get zero
  observations until the episode ends (:class:`PadFinished`).
- :func:`features_only`: a ParallelEnv whose observation is only the 86-dim ``features``
  (what the PPO policies read).
- :class:`AgentSlots`: a ParallelEnv with array observations as fixed slots of arrays, one per
  possible agent, with SB3's conventions (done, ``TimeLimit.truncated``,
  ``terminal_observation``, automatic reset): what :func:`vector_env` + SuperSuit's SB3 wrapper
  give, without SuperSuit (the vector env of ``mabench train``, :mod:`mabench.rollout`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper


class EgoEnv(gym.Env):
    """Single-agent gymnasium view of the ego of a mabench scenario.

    :param scenario: a scenario id or a ParallelEnv made by ``mabench.make``
    :param traffic_agent: drives the other agents (``controlled_vehicles > 1``)
    :param options: passed to ``mabench.make``
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        scenario: Any = "intersection-hard",
        traffic_agent: Any = None,
        render_mode: str | None = None,
        **options: Any,
    ):
        import mabench

        self.par_env = (
            mabench.make(scenario, render_mode=render_mode, **options) if isinstance(scenario, str) else scenario
        )
        self.render_mode = self.par_env.render_mode
        self.observation_space = self.par_env.observation_space("ego")
        self.action_space = self.par_env.action_space("ego")
        self.traffic_agent = traffic_agent
        self._obs: dict = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs, infos = self.par_env.reset(seed=seed, options=options)
        if self.traffic_agent is not None:
            for agent in self.par_env.agents[1:]:
                self.traffic_agent.reset(agent, seed)
        return self._obs["ego"], infos["ego"]

    def _traffic_action(self, agent: str) -> np.ndarray:
        if self.traffic_agent is None:
            return np.array([-2.0 * self._obs[agent]["state"][3], 0.0]).clip(-5, 5)
        return self.traffic_agent.act(self._obs[agent])

    def step(self, action):
        actions = {a: self._traffic_action(a) for a in self.par_env.agents if a != "ego"}
        actions["ego"] = action
        obs, rewards, terms, truncs, infos = self.par_env.step(actions)
        self._obs = obs
        terminated, truncated = terms["ego"], truncs["ego"]
        # The episode of a single-agent view ends with the ego; the others keep the world busy.
        return obs["ego"], float(rewards["ego"]), bool(terminated), bool(truncated), infos["ego"]

    def render(self):
        return self.par_env.render()

    def close(self):
        self.par_env.close()


class FeaturesOnly(BaseParallelWrapper):
    """ParallelEnv wrapper exposing only ``features`` (86,) as each agent's observation."""

    def __init__(self, env):
        super().__init__(env)
        self._spaces = {a: env.observation_space(a)["features"] for a in env.possible_agents}

    def observation_space(self, agent):
        return self._spaces[agent]

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return {a: o["features"] for a, o in obs.items()}, infos

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return {a: o["features"] for a, o in obs.items()}, rewards, terms, truncs, infos


def features_only(env) -> FeaturesOnly:
    return FeaturesOnly(env)


class PadFinished(BaseParallelWrapper):
    """Keep every agent in the step dicts until the episode ends (for vector envs).

    A finished agent gets a zero observation, reward 0, ``terminated=True`` and the info
    ``{"padded": True}`` on each later step (one-step terminal transitions that carry no signal:
    an episode counter such as SB3's ``VecMonitor`` counts each as an episode, so count episodes
    from the infos with an ``outcome`` instead); the episode ends for all when
    the scenario has no live agent left. SuperSuit's ``black_death_v3`` does the same for Box
    observations only, and in 3.11 never ends an episode whose agents terminate without also
    truncating.
    """

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.agents = list(self.env.possible_agents)
        return obs, infos

    def _zeros(self, agent):
        space = self.observation_space(agent)
        if isinstance(space, gym.spaces.Dict):
            return {k: np.zeros(s.shape, s.dtype) for k, s in space.spaces.items()}
        return np.zeros(space.shape, space.dtype)

    def step(self, actions):
        live = {a: actions[a] for a in self.env.agents}
        obs, rewards, terms, truncs, infos = self.env.step(live)
        for agent in self.agents:
            if agent not in obs:
                obs[agent], rewards[agent], terms[agent], truncs[agent], infos[agent] = (
                    self._zeros(agent),
                    0.0,
                    True,
                    False,
                    {"padded": True},
                )
        if not self.env.agents:
            self.agents = []
        return obs, rewards, terms, truncs, infos


def vector_env(env):
    """SuperSuit ``pettingzoo_env_to_vec_env_v1`` of a ParallelEnv: one slot per agent."""
    import supersuit as ss

    return ss.pettingzoo_env_to_vec_env_v1(PadFinished(env) if len(env.possible_agents) > 1 else env)


def sb3_vector_env(env, copies: int = 1, num_cpus: int = 0):
    """A ParallelEnv as a stable-baselines3 ``VecEnv``: :func:`vector_env` (one slot per agent),
    ``copies`` copies by SuperSuit's ``concat_vec_envs_v1`` (``num_cpus`` processes; 0: in this
    one), under SuperSuit's SB3 wrapper with what SB3 needs that it lacks: ``PPO(..., seed=s)``
    works (copy i starts from seed s + i, so a run is reproducible), and every finished slot has
    ``TimeLimit.truncated`` and ``terminal_observation``. ``mabench train --rollout supersuit``
    trains through it."""
    import supersuit as ss
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    def truth(x) -> np.ndarray:
        return np.asarray(x).astype(bool).reshape(-1)

    class SB3VecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper, with seeding and truncations SB3 understands.

        - ``seed``: SuperSuit forwards it to a vector env that has none; kept for the next reset.
        - ``step_wait``: every finished slot gets ``TimeLimit.truncated`` (truncated and not
          terminated) and ``terminal_observation`` (SuperSuit sets the latter only when every
          agent of the environment is done; otherwise the slot's returned observation is the
          agent's final one, before the padding of :class:`~mabench.scenarios.views.PadFinished`).
        """

        _pending_seed = None

        def seed(self, seed=None):
            self._pending_seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def reset(self, seed=None, options=None):
            seed, self._pending_seed = (seed if seed is not None else self._pending_seed), None
            observations, self.reset_infos = self.venv.reset(seed=seed)
            return observations

        def step_wait(self):
            observations, rewards, terminations, truncations, infos = self.venv.step_wait()
            terms, truncs = truth(terminations), truth(truncations)
            dones = terms | truncs
            marked = []
            for i, info in enumerate(infos):
                info = dict(info)  # SuperSuit may hand the same empty dict to several slots
                if dones[i]:
                    info["TimeLimit.truncated"] = bool(truncs[i] and not terms[i])
                    if info.get("terminal_observation") is None:
                        info["terminal_observation"] = np.array(observations[i], copy=True)
                marked.append(info)
            return observations, rewards, dones, marked

    return SB3VecEnv(ss.concat_vec_envs_v1(vector_env(env), copies, num_cpus=num_cpus, base_class="gymnasium"))


class AgentSlots:
    """A ParallelEnv with Box observations as ``k`` fixed slots (its possible agents, in order).

    ``reset(seed)`` returns ``(obs (k, *shape), infos)``; ``step(actions (k, ...))`` returns
    ``(obs, rewards (k,) float32, dones (k,) bool, infos)`` with SB3's conventions, the same as
    ``vector_env`` (with :class:`PadFinished`) under SuperSuit's SB3 wrapper and
    :class:`mabench.training`'s marks:

    - a slot is done when its agent terminated or was truncated; a done slot's info has
      ``TimeLimit.truncated`` (truncated and not terminated: a timeout, so SB3 bootstraps its
      value) and ``terminal_observation`` (the agent's final observation);
    - an agent that finished while others drive on (``k > 1``) gets, until the episode ends, a
      zero observation, reward 0, ``terminated`` and ``padded`` on every step (as :class:`PadFinished`);
    - when no agent is left the episode resets itself (``reset(seed=None)``: the scenario's own
      generator goes on); the returned observations are then the new episode's and each info is
      the final step's updated with the reset's (as SuperSuit's ``MarkovVectorEnv``).
    """

    def __init__(self, env):
        self.env = env
        self.agents = list(env.possible_agents)
        self.k = len(self.agents)
        self.observation_space = env.observation_space(self.agents[0])
        self.action_space = env.action_space(self.agents[0])
        if any(
            env.observation_space(a) != self.observation_space or env.action_space(a) != self.action_space
            for a in self.agents
        ):
            raise ValueError("AgentSlots needs the same observation and action spaces for every agent")
        self._shape = (self.k, *self.observation_space.shape)
        self._dtype = self.observation_space.dtype

    def _stack(self, obs: dict) -> np.ndarray:
        out = np.zeros(self._shape, self._dtype)
        for j, agent in enumerate(self.agents):
            if agent in obs:
                out[j] = obs[agent]
        return out

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._stack(obs), [dict(infos.get(a, {})) for a in self.agents]

    def step(self, actions):
        live = set(self.env.agents)
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: actions[j] for j, a in enumerate(self.agents) if a in live}
        )
        out = self._stack(obs)
        rew = np.zeros(self.k, np.float32)
        dones = np.zeros(self.k, bool)
        marked = []
        for j, agent in enumerate(self.agents):
            if agent in obs:
                rew[j] = rewards[agent]
                terminated, truncated = bool(terms[agent]), bool(truncs[agent])
                info = dict(infos.get(agent) or {})
            else:  # finished on an earlier step: padding, a one-step terminal transition
                terminated, truncated, info = True, False, {"padded": True}
            if terminated or truncated:
                dones[j] = True
                info["TimeLimit.truncated"] = truncated and not terminated
                info["terminal_observation"] = out[j].copy()
            marked.append(info)
        if not self.env.agents:
            out, reset_infos = self.reset()
            marked = [{**info, **reset_info} for info, reset_info in zip(marked, reset_infos)]
        return out, rew, dones, marked

    def close(self) -> None:
        self.env.close()
