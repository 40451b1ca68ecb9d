"""Learned agents: Pure PPO and MPC-RL, acting from a shipped (or given) policy checkpoint.

Each agent reads what its checkpoint records (:mod:`mabench.agents.checkpoint`): the policy's
input is the recorded ``observation_fields`` concatenated in order (legacy checkpoints:
``features`` only), and a checkpoint whose inputs the observation cannot supply is refused
with a :class:`CheckpointError` naming the fields and shapes.

- ``ppo``: the policy maps its input to normalised ``[a, delta]`` in [-1, 1]^2, scaled to the
  action bounds (a in [-5, 5] m/s^2, delta in [-pi/3, pi/3] rad).
- ``mpc_rl`` (paper Section III-C): the policy maps its input to alpha in [-1, 1]; the
  checkpoint's ``v_ref_scaling`` turns it into a reference speed (``"speed_limit"``:
  ``v_ref = 1.5 * speed_limit * (alpha + 1) / 2`` with the speed limit of the route's first
  waypoint; legacy ``"v_max"``: ``v_ref = v_max (alpha + 1) / 2``, v_max = 15 m/s); the MPC's
  collision rule (the checkpoint's ``avoidance``, unless ``avoidance=`` is given) can only lower
  it; the MPC tracks it.
- ``mpc_rl_plus``: the same agent; its default checkpoint is mabench's own MPC-RL, trained over
  ``mpc_plus``'s collision rule (``avoidance="plus"``).

All take ``checkpoint=PATH`` (a ``.json`` written by ``mabench train``); the default is the
checkpoint shipped in ``mabench/checkpoints/``.
"""

from __future__ import annotations

import os
import zlib

import numpy as np
from gymnasium import spaces

from mabench.agents import checkpoint as ckpt
from mabench.agents.base import check_options
from mabench.agents.checkpoint import AVOIDANCE_RULES, V_REF_SCALINGS, CheckpointError, default_checkpoint, load_actor
from mabench.errors import MabenchError, UnknownNameError
from mabench.scenarios.base import ACTION_HIGH

V_REF_POLICIES = ("policy", "constant", "random")  #: MPC-RL's v_ref sources (``v_ref_policy``)
CONSTANT_V_REF = 7.5  #: [m/s] the published ablation's constant reference speed
V_MAX = 15.0  #: [m/s] legacy scaling ``"v_max"``: v_ref = v_max (alpha + 1) / 2
SPEED_LIMIT_FACTOR = (
    1.5  #: scaling ``"speed_limit"``: v_ref = 1.5 speed_limit (alpha + 1) / 2 (docs/decisions.md, Training)
)

#: the policy's own action spaces (normalised)
PPO_ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
MPC_RL_ACTION_SPACE = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def v_ref_from_alpha(alpha: float, scaling: str, speed_limit: float | None = None, v_max: float = V_MAX) -> float:
    """Reference speed [m/s] of an MPC-RL action ``alpha`` in [-1, 1] under ``scaling``."""
    a = (float(np.clip(alpha, -1.0, 1.0)) + 1.0) / 2.0
    if scaling == "speed_limit":
        if speed_limit is None:
            raise ValueError("v_ref scaling 'speed_limit' needs the route's speed limit")
        return SPEED_LIMIT_FACTOR * float(speed_limit) * a
    if scaling == "v_max":
        return float(v_max) * a
    raise ValueError(f"unknown v_ref scaling {scaling!r}; expected one of {V_REF_SCALINGS}")


def route_speed_limit(observation) -> float:
    """The speed limit [m/s] of the route's first waypoint (``observation["route"][0, 3]``)."""
    route = np.asarray(observation["route"])
    if route.ndim != 2 or route.shape[1] < 4:
        raise ValueError(f"v_ref scaling 'speed_limit' needs observation['route'] of shape (K, 4), got {route.shape}")
    return float(route[0, 3])


def _load(agent: str, checkpoint: str | None, observation_space, action_space):
    path = checkpoint if checkpoint is not None else default_checkpoint(agent)
    if checkpoint is None and not os.path.exists(path + ".json"):
        raise CheckpointError(
            f"agent {agent!r} needs a trained policy and none is shipped in {os.path.dirname(path)!r}. "
            f"Train one with `mabench train --agent {agent} --scenario intersection-hard --out runs/{agent}`, "
            f"then pass --agent-option checkpoint=runs/{agent}/policy.json"
        )
    trained = _trained_agent(path)
    if trained is not None and (trained == "ppo") != (agent == "ppo"):
        kind = "an end-to-end PPO policy" if trained == "ppo" else "an MPC-RL policy (it chooses v_ref)"
        fits = "ppo" if trained == "ppo" else "mpc_rl or mpc_rl_plus"
        raise CheckpointError(
            f"checkpoint {path!r} is {kind}, trained as {trained!r}: agent {agent!r} cannot drive with it (use {fits})"
        )
    return load_actor(path, observation_space, action_space)


def _trained_agent(path: str) -> str | None:
    """The ``agent`` a checkpoint's metadata says it was trained as (None if it cannot tell:
    :func:`load_actor` then says what is wrong with the file)."""
    import json

    try:
        with open(ckpt._base(str(path)) + ".json", encoding="utf-8") as fh:
            meta = json.load(fh)
    except (OSError, ValueError):
        return None
    if not isinstance(meta, dict) or meta.get("format") != ckpt.FORMAT:
        return None  # not a policy's metadata (a run result, say): load_actor says so
    agent = meta.get("agent")
    return agent if isinstance(agent, str) else None


class PPOAgent:
    """Pure PPO: end-to-end acceleration and steering from the checkpoint's observation fields."""

    def __init__(self, actor):
        self.actor = actor

    @property
    def observation_fields(self) -> list[str]:
        return self.actor.fields

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        pass

    def act(self, observation) -> np.ndarray:
        u = self.actor(self.actor.input(observation))
        return np.asarray(u, dtype=np.float64) * ACTION_HIGH


class MPCRLAgent:
    """MPC-RL: PPO picks the reference speed, the MPC (with its collision rule) tracks it.

    :param actor: the checkpoint's actor (alpha in [-1, 1])
    :param avoidance: the MPC's collision rule (default: the checkpoint's, with the parameters it
        recorded, ``avoidance_options``); the MPC takes the options the checkpoint recorded
        (``mpc_options``), then ``**mpc_options``
    :param v_ref_scaling: how alpha becomes v_ref (default: the checkpoint's)
    :param v_max: [m/s] of the legacy ``"v_max"`` scaling
    :param v_ref_policy: where v_ref comes from: ``"policy"`` (the checkpoint, default), or the
        published code's ablations ``"constant"`` (``constant_v_ref`` m/s every step, no RL) and
        ``"random"`` (alpha uniform in [-1, 1] every step, seeded by the episode's seed)
    :param constant_v_ref: [m/s] of ``v_ref_policy="constant"`` (the published ablation's 7.5)
    """

    def __init__(
        self,
        actor,
        avoidance: str | None = None,
        v_ref_scaling: str | None = None,
        v_max: float = V_MAX,
        v_ref_policy: str = "policy",
        constant_v_ref: float = CONSTANT_V_REF,
        **mpc_options,
    ):
        from mabench.agents.mpc import make_mpc

        self.actor = actor
        self.avoidance = avoidance or ckpt.avoidance(actor.meta)
        self.v_ref_scaling = v_ref_scaling or ckpt.v_ref_scaling(actor.meta)
        if self.avoidance not in AVOIDANCE_RULES:
            from mabench.options import close_match

            close = close_match(self.avoidance, AVOIDANCE_RULES)
            raise MabenchError(
                f"avoidance must be one of {list(AVOIDANCE_RULES)}, got {self.avoidance!r}"
                + (f" (did you mean {close!r}?)" if close else "")
            )
        if self.v_ref_scaling not in V_REF_SCALINGS:
            raise MabenchError(f"v_ref_scaling must be one of {V_REF_SCALINGS}, got {self.v_ref_scaling!r}")
        if v_ref_policy not in V_REF_POLICIES:
            raise UnknownNameError("v_ref_policy", v_ref_policy, V_REF_POLICIES)
        if not (np.isfinite(constant_v_ref) and constant_v_ref >= 0):
            raise MabenchError(f"constant_v_ref must be a finite speed >= 0 m/s, got {constant_v_ref!r}")
        self.v_max = float(v_max)
        self.v_ref_policy, self.constant_v_ref = v_ref_policy, float(constant_v_ref)
        # the rule as the policy was trained with it (its recorded parameters), unless another rule is asked for
        trained = ckpt.avoidance_options(actor.meta) if self.avoidance == ckpt.avoidance(actor.meta) else {}
        self.avoidance_options = trained
        self.trained_mpc_options = ckpt.mpc_options(actor.meta)  # e.g. the solver's cold starts
        self.mpc = make_mpc(avoidance=self.avoidance, **{**self.trained_mpc_options, **trained, **mpc_options})
        self.last_v_ref: float | None = None
        self._rng = np.random.default_rng()

    @property
    def observation_fields(self) -> list[str]:
        return self.actor.fields

    @property
    def solver_failures(self) -> int:
        return self.mpc.solver_failures

    @property
    def last_plan(self):
        return self.mpc.last_plan

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        self.mpc.reset(agent_id, seed)
        # seeded per episode and per car: in a multi-agent cell each car draws its own sequence
        self._rng = np.random.default_rng(
            None if seed is None else [int(seed), zlib.crc32(agent_id.encode()), 0x76726566]
        )

    def v_ref(self, observation) -> float:
        """The reference speed [m/s] the policy (or the ablation) picks for this observation."""
        if self.v_ref_policy == "constant":
            return self.constant_v_ref
        if self.v_ref_policy == "random":
            alpha = float(self._rng.uniform(-1.0, 1.0))
        else:
            alpha = float(self.actor(self.actor.input(observation))[0])
        limit = route_speed_limit(observation) if self.v_ref_scaling == "speed_limit" else None
        return v_ref_from_alpha(alpha, self.v_ref_scaling, limit, self.v_max)

    def act(self, observation) -> np.ndarray:
        self.last_v_ref = self.v_ref(observation)
        return self.mpc.act_with_speed(observation, self.last_v_ref)


def make_ppo(observation_space, action_space, **options) -> PPOAgent:
    """Pure PPO (stable-baselines3 policy, end-to-end [a, delta] from the recorded observation fields)."""
    opts = check_options("ppo", options, {"checkpoint": str})
    return PPOAgent(_load("ppo", opts.get("checkpoint"), observation_space, PPO_ACTION_SPACE))


def _make_mpc_rl(name: str, observation_space, options) -> MPCRLAgent:
    opts = check_options(
        name,
        options,
        {
            "checkpoint": str,
            "v_max": float,
            "avoidance": str,
            "v_ref_policy": str,
            "constant_v_ref": float,
            "mpc_horizon": int,
        },
    )
    actor = _load(name, opts.pop("checkpoint", None), observation_space, MPC_RL_ACTION_SPACE)
    if "v_max" in opts and ckpt.v_ref_scaling(actor.meta) != "v_max":
        raise MabenchError(
            f"agent {name!r}: option 'v_max' applies to checkpoints with v_ref_scaling 'v_max'; "
            f"this one scales by {ckpt.v_ref_scaling(actor.meta)!r}"
        )
    return MPCRLAgent(actor, **opts)


def make_mpc_rl(observation_space, action_space, **options) -> MPCRLAgent:
    """MPC-RL (PPO chooses the reference speed, the CasADi MPC tracks it with the checkpoint's collision rule)."""
    return _make_mpc_rl("mpc_rl", observation_space, options)


def make_mpc_rl_plus(observation_space, action_space, **options) -> MPCRLAgent:
    """mabench's MPC-RL: the same RL over ``mpc_plus``'s collision rule (its own checkpoint)."""
    return _make_mpc_rl("mpc_rl_plus", observation_space, options)


__all__ = [
    "PPOAgent",
    "MPCRLAgent",
    "make_ppo",
    "make_mpc_rl",
    "make_mpc_rl_plus",
    "v_ref_from_alpha",
    "route_speed_limit",
    "PPO_ACTION_SPACE",
    "MPC_RL_ACTION_SPACE",
    "V_MAX",
]
