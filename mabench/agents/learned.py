"""Learned agents: Pure PPO and MPC-RL, acting from a shipped (or given) policy checkpoint.

- ``ppo``: the policy maps ``features`` (86,) to normalised ``[a, delta]`` in [-1, 1]^2,
  scaled to the action bounds (a in [-5, 5] m/s^2, delta in [-pi/3, pi/3] rad).
- ``mpc_rl`` (paper Section III-C): the policy maps ``features`` to alpha in [-1, 1];
  ``v_ref = v_max (alpha + 1) / 2``; the TTC collision logic can only lower it; the MPC
  tracks it.

Both take ``checkpoint=PATH`` (a ``.json`` written by ``mabench train``); the default is
the checkpoint shipped in ``mabench/checkpoints/``.
"""
from __future__ import annotations

import os

import numpy as np
from gymnasium import spaces

from mabench.agents.base import check_options
from mabench.agents.checkpoint import CheckpointError, default_checkpoint, load_actor
from mabench.scenarios.base import ACTION_HIGH

V_MAX = 15.0  #: [m/s] (SPEC: v_max for v_ref = v_max (alpha + 1) / 2)

#: the policy's own action spaces (normalised)
PPO_ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
MPC_RL_ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def _load(agent: str, checkpoint: str | None, observation_space, action_space):
    path = checkpoint or default_checkpoint(agent)
    if checkpoint is None and not os.path.exists(path + ".json"):
        raise CheckpointError(
            f"agent {agent!r} needs a trained policy and none is shipped in {os.path.dirname(path)!r}. "
            f"Train one with `mabench train --agent {agent} --scenario intersection-hard --out runs/{agent}`, "
            f"then pass --agent-option checkpoint=runs/{agent}/policy.json"
        )
    features_space = observation_space["features"] if isinstance(observation_space, spaces.Dict) else observation_space
    return load_actor(path, features_space, action_space)


class PPOAgent:
    """Pure PPO: end-to-end acceleration and steering from the 86-dim features."""

    def __init__(self, actor):
        self.actor = actor

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        pass

    def act(self, observation) -> np.ndarray:
        u = self.actor(observation["features"])
        return np.asarray(u, dtype=np.float64) * ACTION_HIGH


class MPCRLAgent:
    """MPC-RL: PPO picks the reference speed, the MPC (with TTC collision avoidance) tracks it."""

    def __init__(self, actor, v_max: float = V_MAX, **mpc_options):
        from mabench.agents.mpc import make_mpc

        self.actor = actor
        self.v_max = v_max
        self.mpc = make_mpc(**mpc_options)
        self.last_v_ref = None

    @property
    def solver_failures(self) -> int:
        return self.mpc.solver_failures

    @property
    def last_plan(self):
        return self.mpc.last_plan

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        self.mpc.reset(agent_id, seed)

    def v_ref(self, features: np.ndarray) -> float:
        alpha = float(self.actor(features)[0])
        return self.v_max * (alpha + 1.0) / 2.0

    def act(self, observation) -> np.ndarray:
        self.last_v_ref = self.v_ref(observation["features"])
        return self.mpc.act_with_speed(observation, self.last_v_ref)


def make_ppo(observation_space, action_space, **options) -> PPOAgent:
    """Pure PPO (stable-baselines3 policy, end-to-end [a, delta] from features)."""
    opts = check_options("ppo", options, {"checkpoint": str})
    return PPOAgent(_load("ppo", opts.get("checkpoint"), observation_space, PPO_ACTION_SPACE))


def make_mpc_rl(observation_space, action_space, **options) -> MPCRLAgent:
    """MPC-RL (PPO chooses the reference speed, the CasADi MPC tracks it)."""
    opts = check_options("mpc_rl", options, {"checkpoint": str, "v_max": float})
    actor = _load("mpc_rl", opts.pop("checkpoint", None), observation_space, MPC_RL_ACTION_SPACE)
    return MPCRLAgent(actor, **opts)
