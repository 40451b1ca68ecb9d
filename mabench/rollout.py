"""The vector env and the rollout loop of ``mabench train`` (throughput: docs/performance.md).

:class:`ProcVecEnv` is an SB3 ``VecEnv`` of ``n`` copies of an environment, each an
:class:`~mabench.scenarios.views.AgentSlots` (``k`` agent slots sharing the policy), each copy in
its own worker process (with one copy: in this process). :class:`WorkerPPO` is SB3's PPO whose
rollouts are collected by the copies themselves:

- at a rollout's start the main process sends every copy the policy's weights (actor, critic,
  ``log_std``) and its share of the exploration noise; each copy then runs its
  ``n_steps`` on its own, evaluating the policy itself (float32 NumPy products, far cheaper than
  SB3's ``policy(obs)`` per step), and sends back the whole rollout in
  one message. No message, no process switch and no wait for the slowest copy on every step
  (SuperSuit's and SB3's vector envs step all copies in lockstep: an episode reset, about ten
  steps of work, in one copy stalls the others, and every step costs each process a wake-up);
- the noise of a whole rollout is drawn at its start from torch's global generator
  (``(n_steps, n_envs, action_dim)`` standard normals, what SB3's ``distribution.sample()``
  draws step by step) and copy i's step t uses row t of its slots: the same Gaussian policy,
  and a run does not depend on which copy finishes first, so the same seed gives the same run
  for a given ``--envs``;
- the update (``PPO.train``) is SB3's own, in the main process, while the copies wait.

What is stored is what SB3's ``collect_rollouts`` stores: the observation, the unclipped action,
its log-probability and value, the reward (on a truncation plus ``gamma * V(terminal
observation)``, SB3's bootstrap of timeouts), the episode starts. Callbacks see the rollout
after it is complete: ``on_rollout_start`` before it, then one ``on_step`` per row (all copies'
step t, in order) with ``locals`` ``rewards`` (before the bootstrap), ``dones``, ``infos``,
``actions``, ``clipped_actions``, ``values`` and ``log_probs`` of that row and ``num_timesteps``
counted as in SB3, then ``on_rollout_end``. An ``on_step`` returning False ends training before
the update, as in SB3.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import traceback
from collections.abc import Callable
from multiprocessing.connection import wait as wait_connections
from typing import Any, cast

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv

from mabench._signals import worker_signals
from mabench.errors import MabenchError

__all__ = ["ProcVecEnv", "WorkerPPO", "policy_weights"]


# ---------------------------------------------------------------- the policy, in NumPy


def policy_weights(policy) -> dict[str, Any] | None:
    """The actor's and critic's weights of an SB3 ``MlpPolicy`` (tanh or identity layers, flat
    observations) as float32 NumPy arrays for :func:`evaluate`; None for any other policy."""
    import torch
    from torch import nn

    extractor = policy.mlp_extractor
    nets = (list(extractor.policy_net), list(extractor.value_net))
    if policy.squash_output or type(policy.features_extractor).__name__ != "FlattenExtractor":
        return None
    if not all(isinstance(m, (nn.Linear, nn.Tanh)) for net in nets for m in net):
        return None

    def layers(net, head):
        out = []
        for m in net + [head]:
            if isinstance(m, nn.Linear):
                out.append(
                    [
                        m.weight.detach().numpy().T.astype(np.float32, order="C"),
                        m.bias.detach().numpy().astype(np.float32),
                        False,
                    ]
                )
            elif out:
                out[-1][2] = True
            else:
                return None  # an activation before any layer
        return out

    with torch.no_grad():
        pi, vf = layers(nets[0], policy.action_net), layers(nets[1], policy.value_net)
        if pi is None or vf is None:
            return None
        log_std = policy.log_std.detach().numpy().astype(np.float64).reshape(-1)
    return {
        "pi": pi,
        "vf": vf,
        "std": np.exp(log_std).astype(np.float32),
        "log_norm": float(-np.sum(log_std) - 0.5 * log_std.size * math.log(2.0 * math.pi)),
    }


def _mlp(x: np.ndarray, layers) -> np.ndarray:
    for w, b, tanh in layers:
        x = x @ w + b
        if tanh:
            x = np.tanh(x)
    return x


def evaluate(weights: dict[str, Any], obs: np.ndarray, value_only: bool = False):
    """(Gaussian mean (n, action_dim), value (n,)) of flat float32 observations (n, obs_dim)."""
    x = np.ascontiguousarray(obs, dtype=np.float32).reshape(len(obs), -1)
    value = _mlp(x, weights["vf"]).reshape(-1)
    return (None if value_only else _mlp(x, weights["pi"])), value


# ---------------------------------------------------------------- one copy


class _Copy:
    """One environment copy and its running state (last observation, episode starts)."""

    def __init__(self, slots):
        self.slots = slots
        self.k = slots.k
        self.last_obs: Any = None  # the copy's last observations (an array), from reset() on
        self.starts = np.ones(self.k, bool)

    def reset(self, seed=None):
        obs, infos = self.slots.reset(seed=seed)
        self.last_obs, self.starts = obs, np.ones(self.k, bool)
        return obs, infos

    def step(self, actions):
        obs, rewards, dones, infos = self.slots.step(actions)
        self.last_obs, self.starts = obs, dones
        return obs, rewards, dones, infos

    def rollout(self, spec: dict[str, Any], stop=None) -> dict[str, Any] | None:
        """``spec["noise"].shape[0]`` steps with the policy ``spec["weights"]``; None if ``stop``
        was set on the way."""
        weights, noise, gamma = spec["weights"], spec["noise"], np.float32(spec["gamma"])
        low, high, action_shape = spec["low"], spec["high"], spec["action_shape"]
        T, k = noise.shape[0], self.k
        std, log_norm = weights["std"], weights["log_norm"]
        out: dict[str, Any] = {
            "obs": np.empty((T, *np.shape(self.last_obs)), np.float32),
            "actions": np.empty(noise.shape, np.float32),
            "clipped_actions": np.empty(noise.shape, np.float32),
            "rewards": np.empty((T, k), np.float32),
            "raw_rewards": np.empty((T, k), np.float32),
            "episode_starts": np.empty((T, k), np.float32),
            "values": np.empty((T, k), np.float32),
            "log_probs": np.empty((T, k), np.float32),
            "dones": np.empty((T, k), bool),
            "infos": [],
        }
        log_probs = (log_norm - 0.5 * np.sum(noise.astype(np.float64) ** 2, axis=2)).astype(np.float32)
        for t in range(T):
            if stop is not None and stop.value:
                return None
            obs = self.last_obs
            mean, value = evaluate(weights, obs)
            action = (mean + std * noise[t]).astype(np.float32)
            clipped = np.clip(action, low, high)
            out["obs"][t] = obs
            out["actions"][t] = action
            out["clipped_actions"][t] = clipped
            out["values"][t] = value
            out["episode_starts"][t] = self.starts
            new_obs, rewards, dones, infos = self.step(clipped.reshape((k, *action_shape)))
            out["raw_rewards"][t] = rewards
            bootstrapped = np.array(rewards, dtype=np.float32)
            for j in np.flatnonzero(dones):
                info = infos[j]
                if info.get("terminal_observation") is not None and info.get("TimeLimit.truncated", False):
                    bootstrapped[j] += (
                        gamma * evaluate(weights, np.asarray(info["terminal_observation"])[None], True)[1][0]
                    )
            out["rewards"][t] = bootstrapped
            out["dones"][t] = dones
            out["infos"].append(infos)
        out["log_probs"][:] = log_probs
        out["last_obs"] = np.asarray(self.last_obs, np.float32)
        out["last_values"] = evaluate(weights, self.last_obs, True)[1].astype(np.float32)
        out["last_dones"] = np.asarray(self.starts, bool)
        return out

    def close(self) -> None:
        self.slots.close()


def _worker(conn, make_slots: Callable[[], Any], stop, parent: int, inherited: list) -> None:
    """A copy's process: build the env, then answer ``reset`` / ``step`` / ``rollout`` / ``close``.

    It ends when told to, when its pipe closes, or when the main process (``parent``) is gone
    (checked every step of a rollout and every second while idle)."""
    worker_signals()  # Ctrl-C and terminations are the main process's to handle
    for other in inherited:  # the main process's ends of the pipes (else no EOF when it dies)
        other.close()
    orphaned = _Orphaned(stop, parent)
    try:
        copy = _Copy(make_slots())
        t = os.times()
        conn.send(("ok", (copy.slots.observation_space, copy.slots.action_space, copy.k, t.user + t.system)))
    except Exception:  # noqa: BLE001 -- reported to the main process
        conn.send(("error", traceback.format_exc()))
        return
    try:
        while True:
            while not conn.poll(1.0):
                if os.getppid() != parent:
                    return
            command, data = conn.recv()
            if command == "rollout":
                conn.send(("ok", copy.rollout(data, orphaned)))
            elif command == "step":
                conn.send(("ok", copy.step(data)))
            elif command == "reset":
                conn.send(("ok", copy.reset(seed=data)))
            elif command == "close":
                copy.close()
                t = os.times()
                conn.send(("ok", t.user + t.system))  # the worker's CPU time so far [s]
                return
            else:
                conn.send(("error", f"unknown command {command!r}"))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        return
    except Exception:  # noqa: BLE001
        try:
            conn.send(("error", traceback.format_exc()))
        except (BrokenPipeError, OSError):
            pass


class _Orphaned:
    """``.value`` is true once the stop flag is set or the main process is gone."""

    def __init__(self, stop, parent: int):
        self.stop, self.parent = stop, parent

    @property
    def value(self) -> bool:
        return bool(self.stop.value) or os.getppid() != self.parent


class _Local:
    """A copy in the main process, with a worker's interface."""

    def __init__(self, make_slots):
        self.copy = _Copy(make_slots())
        self._result = None

    def request(self, command: str, data: Any) -> None:
        if command == "rollout":
            self._result = self.copy.rollout(data)
        elif command == "step":
            self._result = self.copy.step(data)
        else:
            self._result = self.copy.reset(seed=data)

    def result(self):
        result, self._result = self._result, None
        return result

    def close(self) -> float | None:
        self.copy.close()
        return None


class _Remote:
    """A copy in a worker process (forked: the factory is not pickled)."""

    def __init__(self, make_slots, ctx, stop, others: list):
        self.conn, child = ctx.Pipe()
        inherited = [c.conn for c in others] + [self.conn]
        self.process = ctx.Process(target=_worker, args=(child, make_slots, stop, os.getpid(), inherited), daemon=True)
        self.process.start()
        child.close()
        self.pending = True  # the "ready" message

    def request(self, command: str, data: Any) -> None:
        self.conn.send((command, data))
        self.pending = True

    def result(self):
        try:
            status, payload = self.conn.recv()
        except EOFError:
            raise MabenchError(f"an environment worker (pid {self.process.pid}) died") from None
        self.pending = False
        if status != "ok":
            raise MabenchError(f"an environment worker failed:\n{payload}")
        return payload

    def close(self) -> float | None:
        """Stop the worker; returns its CPU time [s] (None if it did not say)."""
        cpu = None
        try:
            if self.pending and self.conn.poll(30.0):
                self.conn.recv()  # a request in flight (e.g. after Ctrl-C; the stop flag is set)
            self.conn.send(("close", None))
            if self.conn.poll(10.0):
                status, payload = self.conn.recv()
                cpu = payload if status == "ok" else None
        except (EOFError, BrokenPipeError, OSError):
            pass
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(1.0)
        self.conn.close()
        return cpu


class ProcVecEnv(VecEnv):
    """SB3 vector env of ``n_copies`` copies of ``make_slots()`` (an ``AgentSlots``-like object:
    ``k``, ``observation_space``, ``action_space``, ``reset(seed)``, ``step(actions)``, ``close()``).

    Slots are numbered copy by copy (copy i holds slots ``i k .. i k + k - 1``). With
    ``n_copies > 1`` every copy has its own worker process (forked; ``processes=False``: all in
    this process). Seeding as in :mod:`mabench.training`: ``seed(s)`` is kept for the next
    ``reset()``, where copy i starts from ``s + i``; later episodes continue each copy's own
    generator. Besides SB3's ``step_async`` / ``step_wait`` (all copies in lockstep),
    :meth:`rollouts` runs whole rollouts in the copies (:class:`WorkerPPO`). After ``close()``,
    ``workers_cpu_s`` holds the worker processes' CPU times [s] since they were built (not set
    without workers).
    """

    workers_cpu_s: list[float] | None = None

    def __init__(self, make_slots: Callable[[], Any], n_copies: int, processes: bool | None = None):
        if n_copies < 1:
            raise MabenchError(f"need at least one environment copy, got {n_copies}")
        processes = n_copies > 1 if processes is None else processes
        self.copies: list = []
        self._ready_cpu = None
        self._closed = False
        try:
            if processes:
                ctx = mp.get_context("fork")
                self._stop = ctx.RawValue("b", 0)
                for _ in range(n_copies):
                    self.copies.append(_Remote(make_slots, ctx, self._stop, list(self.copies)))
                spaces = [c.result() for c in self.copies]
                self._ready_cpu = [x[3] for x in spaces]
            else:
                self._stop = None
                self.copies = [_Local(make_slots) for _ in range(n_copies)]
                spaces = [(c.copy.slots.observation_space, c.copy.slots.action_space, c.copy.k) for c in self.copies]
        except BaseException:
            self.close()
            raise
        observation_space, action_space, self.k = spaces[0][:3]
        self.n_copies = n_copies
        self._pending_seed: int | None = None
        super().__init__(n_copies * self.k, observation_space, action_space)

    def slots_of(self, copy: int) -> slice:
        return slice(copy * self.k, (copy + 1) * self.k)

    def rollouts(self, specs: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Run ``specs[i]`` (see ``_Copy.rollout``) in copy i, all at once; their results."""
        for c, spec in zip(self.copies, specs):
            c.request("rollout", spec)
        if not isinstance(self.copies[0], _Remote):
            return [c.result() for c in self.copies]
        results: dict[int, Any] = {}
        by_conn = {c.conn: i for i, c in enumerate(self.copies)}
        while len(results) < len(self.copies):
            for conn in wait_connections([c for c, i in by_conn.items() if i not in results]):
                results[by_conn[conn]] = self.copies[by_conn[conn]].result()
        return [results[i] for i in range(len(self.copies))]

    # ----------------------------------------------------------- SB3 VecEnv
    def seed(self, seed: int | None = None):
        self._pending_seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def reset(self):
        seed, self._pending_seed = self._pending_seed, None
        for i, c in enumerate(self.copies):
            c.request("reset", None if seed is None else seed + i)
        results = [c.result() for c in self.copies]
        self.reset_infos = [info for _, infos in results for info in infos]
        return np.concatenate([obs for obs, _ in results])

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions)
        for i, c in enumerate(self.copies):
            c.request("step", actions[self.slots_of(i)])

    def step_wait(self):
        results = [c.result() for c in self.copies]
        obs = np.concatenate([r[0] for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        return obs, rewards, dones, [info for r in results for info in r[3]]

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if getattr(self, "_stop", None) is not None:
            self._stop.value = 1  # a rollout in flight stops at its next step
        cpu = [c.close() for c in self.copies]
        if self._ready_cpu and all(x is not None for x in cpu):
            self.workers_cpu_s = [float(x - r) for x, r in zip(cpu, self._ready_cpu)]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "render_mode":
            return [None] * self.num_envs
        raise AttributeError(attr_name)

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"ProcVecEnv does not set attributes of its environments ({attr_name!r})")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise AttributeError(f"ProcVecEnv does not call methods of its environments ({method_name!r})")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * self.num_envs


class WorkerPPO(PPO):
    """SB3's PPO whose rollouts on a :class:`ProcVecEnv` are run by its copies (see the module
    docstring); on any other vector env, or with a policy :func:`policy_weights` cannot read,
    it is SB3's PPO."""

    def collect_rollouts(self, env, callback, rollout_buffer, n_rollout_steps: int) -> bool:
        import torch
        from gymnasium import spaces

        weights = policy_weights(self.policy) if isinstance(env, ProcVecEnv) else None
        if weights is None or self.use_sde or not isinstance(self.action_space, spaces.Box):
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        assert self._last_obs is not None, "No previous observation was provided"
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()

        T, n = n_rollout_steps, env.num_envs
        a_dim = int(np.prod(self.action_space.shape))
        noise = torch.randn((T, n, a_dim)).numpy()  # torch's global generator, as SB3's sampling
        base = {
            "weights": weights,
            "gamma": float(self.gamma),
            "action_shape": tuple(self.action_space.shape),
            "low": self.action_space.low.reshape(-1).astype(np.float32),
            "high": self.action_space.high.reshape(-1).astype(np.float32),
        }
        parts = env.rollouts(
            [{**base, "noise": np.ascontiguousarray(noise[:, env.slots_of(c)])} for c in range(env.n_copies)]
        )

        def joined(key: str) -> np.ndarray:
            return np.concatenate([p[key] for p in parts], axis=1)

        buf = rollout_buffer
        buf.observations[:] = joined("obs").reshape(buf.observations.shape)
        buf.actions[:] = joined("actions").reshape(buf.actions.shape)
        buf.rewards[:] = joined("rewards")
        buf.episode_starts[:] = joined("episode_starts")
        buf.values[:] = joined("values")
        buf.log_probs[:] = joined("log_probs")
        raw, dones_all, clipped = joined("raw_rewards"), joined("dones"), joined("clipped_actions")
        last_dones = np.concatenate([p["last_dones"] for p in parts])
        self._last_obs = np.concatenate([p["last_obs"] for p in parts]).reshape(
            np.shape(cast(np.ndarray, self._last_obs))
        )
        self._last_episode_starts = last_dones

        for t in range(T):
            self.num_timesteps += n
            infos = [info for p in parts for info in p["infos"][t]]
            dones = dones_all[t]
            callback.update_locals(
                {
                    "rewards": raw[t].copy(),
                    "dones": dones,
                    "infos": infos,
                    "actions": buf.actions[t].copy(),
                    "clipped_actions": clipped[t],
                    "values": torch.from_numpy(buf.values[t].copy()),
                    "log_probs": torch.from_numpy(buf.log_probs[t].copy()),
                }
            )
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, dones)
        buf.pos, buf.full = T, True
        last_values = np.concatenate([p["last_values"] for p in parts])
        buf.compute_returns_and_advantage(last_values=torch.from_numpy(last_values), dones=last_dones)
        callback.update_locals({"rewards": raw[T - 1], "dones": last_dones, "infos": []})
        callback.on_rollout_end()
        return True
