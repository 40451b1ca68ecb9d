"""Training PPO and MPC-RL policies with stable-baselines3 (the paper's hyper-parameter table).

Agents (``mabench train --agent ...``):

=============== ================================ ========================= =================
agent           policy input                     policy output             collision rule
=============== ================================ ========================= =================
``ppo``         ``features`` + ``navigation``    [a, delta] in [-1, 1]^2   (none: end to end)
``mpc_rl``      ``features`` + ``navigation``    alpha in [-1, 1]          ``"published"``
``mpc_rl_plus`` ``features`` + ``navigation``    alpha in [-1, 1]          ``"plus"``
=============== ================================ ========================= =================

MPC-RL turns alpha into ``v_ref = 1.5 * speed_limit * (alpha + 1) / 2`` (speed limit of the
route's first waypoint, ``observation["route"][0, 3]``) and the MPC, its collision rule on, tracks
it inside the environment step. The scenario's ParallelEnv is wrapped (:class:`PolicyActionEnv`)
so each agent observes its policy input and acts in normalised units, then turned into an SB3
vector env of ``envs`` copies x ``k`` agent slots, so ``controlled_vehicles=k`` trains one shared
policy on k agents at once. Two implementations (``TrainConfig.rollout``), the same episodes and
marks:

- ``"workers"`` (default): :class:`mabench.rollout.ProcVecEnv` (each copy an
  :class:`~mabench.scenarios.views.AgentSlots` in its own worker process) and
  :class:`mabench.rollout.WorkerPPO`: each copy runs its share of a rollout on its own, the policy
  evaluated in the copy, and sends it back in one message (``benchmarks/bench_train.py``);
- ``"supersuit"``: the previous path, SuperSuit (``pettingzoo_env_to_vec_env_v1``,
  ``concat_vec_envs_v1``) under :class:`SB3VecEnv` and SB3's ``PPO.collect_rollouts``; kept for
  comparisons.

Episode ends: SuperSuit's SB3 wrapper reports ``done = terminated or truncated`` and marks
neither the truncation nor (unless every agent of the environment finished) the final
observation, so SB3 would treat a timeout as a terminal state. Both paths mark every finished
slot (:class:`SB3VecEnv`, :class:`~mabench.scenarios.views.AgentSlots`):
``infos[i]["TimeLimit.truncated"]`` is True exactly when the agent was truncated (a timeout) and
not terminated (success, collision, wrong exit, off-road), and
``infos[i]["terminal_observation"]`` holds its final observation, so SB3's PPO bootstraps the
value of a timeout and not of a termination.

A run directory holds ``progress.csv`` (one row per update: losses, entropy, mean return,
success rate, steps/s, the wall time of the rollout and of the previous update, that update's CPU
time in the main process; resumed segments keep theirs as ``progress.<steps>.csv``), ``run.json``
(the run's arguments and its segments: steps, wall time, throughput), ``resume/`` (the resumable
training state, below), optionally TensorBoard event files (``tensorboard=True``; not needed for
anything, keep them out of git) and the exported ``policy.safetensors`` + ``policy.json``, the shippable checkpoint
(loads without unpickling, see :mod:`mabench.agents.checkpoint`).

Resumable state (``resume/state.json`` + the ``resume/state-<steps>.safetensors`` it names; no
pickle, no ``model.zip``), written at the end of every run (also after Ctrl-C) and every
``checkpoint_every`` steps at an update boundary:

- restored: the policy and value networks and ``log_std`` (``policy.*`` tensors), Adam's moments
  and step counts (``optimizer.*`` tensors, its param groups in JSON), ``num_timesteps`` and
  ``n_updates``, the hyper-parameters, observation fields and collision rule of the run, and the
  global RNG states of Python, NumPy and torch (JSON) that SB3 draws actions and minibatches from;
- not restored: the episodes that were running and the environments' own generators (a
  resumed segment starts new episodes, seeded ``seed + num_timesteps``, so it is reproducible
  but not the bitwise continuation of an uninterrupted run), and the steps of a rollout that an
  interrupt cut short (the state is the last update's, with that update's step count; an
  interrupt in the middle of an update keeps the partly updated networks).
"""

from __future__ import annotations

import csv
import glob
import json
import os
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

from mabench import _signals, provenance
from mabench._io import make_out_dir
from mabench.agents.checkpoint import concat_space, input_prefix, policy_input, sha256
from mabench.agents.learned import MPC_RL_ACTION_SPACE, PPO_ACTION_SPACE, route_speed_limit, v_ref_from_alpha
from mabench.errors import MabenchError
from mabench.scenarios.base import ACTION_HIGH
from mabench.scenarios.observation import NAVIGATION_V2_DIM

#: SB3 PPO hyper-parameters of the paper (its hyper-parameter table)
PAPER_HYPERPARAMETERS = {
    "n_steps_total": 4096,  # rollout steps per update, over all envs and agents
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 1e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "max_grad_norm": 0.5,
    "ent_coef": 0.0,
    "net_arch": [512, 256],
}

#: what each trainable agent reads, drives and avoids with
AGENTS: dict[str, dict[str, Any]] = {
    "ppo": {"observation_fields": ["features", "navigation"], "avoidance": None, "v_ref_scaling": None},
    "mpc_rl": {
        "observation_fields": ["features", "navigation"],
        "avoidance": "published",
        "v_ref_scaling": "speed_limit",
    },
    "mpc_rl_plus": {
        "observation_fields": ["features", "navigation"],
        "avoidance": "plus",
        "v_ref_scaling": "speed_limit",
    },
}

#: MPC options of MPC-RL training (recorded in the run and its checkpoint, whose agent uses
#: them): with the policy's v_ref drawn afresh every step the warm-started solve is slow after
#: each jump, a cold start is not (``MPCController``'s ``cold_start_jump``; same NLP, same tolerance)
TRAIN_MPC_OPTIONS: dict[str, Any] = {"cold_start_jump": 1.0}

STATE_FORMAT = "mabench.train-state/1"
STATE_DIR = "resume"


def _check_agent(agent: str) -> dict[str, Any]:
    if agent not in AGENTS:
        raise MabenchError(f"training supports agents {sorted(AGENTS)}, got {agent!r}")
    return AGENTS[agent]


def action_space_of(agent: str):
    return PPO_ACTION_SPACE if agent == "ppo" else MPC_RL_ACTION_SPACE


class PolicyActionEnv(BaseParallelWrapper):
    """ParallelEnv in the policy's units: observation = the policy input, action normalised.

    :param agent: ``"ppo"``, ``"mpc_rl"`` or ``"mpc_rl_plus"``
    :param observation_fields: fields concatenated into the policy input (default: the agent's)
    :param avoidance: the MPC's collision rule (MPC-RL; default: the agent's)
    :param prefix: fields read in an older, shorter layout (:func:`mabench.agents.checkpoint.input_prefix`)

    For MPC-RL each agent has its own MPC (warm start and conflict memory are per car).
    """

    def __init__(
        self,
        env,
        agent: str,
        observation_fields: list[str] | None = None,
        avoidance: str | None = None,
        mpc_options: dict[str, Any] | None = None,
        prefix: dict[str, int] | None = None,
    ):
        super().__init__(env)
        self.prefix = dict(prefix or {})
        spec = _check_agent(agent)
        self.kind = agent
        self.fields = list(observation_fields or spec["observation_fields"])
        self.avoidance = avoidance or spec["avoidance"]
        self.v_ref_scaling = spec["v_ref_scaling"]
        try:
            self._obs_spaces = {
                a: concat_space(env.observation_space(a), self.fields, self.prefix) for a in env.possible_agents
            }
        except KeyError as exc:
            raise MabenchError(f"the scenario's observation has no field(s) {exc.args[0]}") from None
        self._act_spaces = {a: action_space_of(agent) for a in env.possible_agents}
        self._mpcs = {}
        if agent != "ppo":
            from mabench.agents.mpc import make_mpc

            self._mpcs = {a: make_mpc(avoidance=self.avoidance, **(mpc_options or {})) for a in env.possible_agents}
        self._last_obs: dict = {}

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    def _policy_obs(self, obs: dict) -> dict:
        return {a: policy_input(o, self.fields, self.prefix) for a, o in obs.items()}

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        for agent_id, mpc in self._mpcs.items():
            mpc.reset(agent_id, seed)
        self._last_obs = obs
        return self._policy_obs(obs), infos

    def physical_action(self, agent: str, action) -> np.ndarray:
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if self.kind == "ppo":
            return u * ACTION_HIGH
        obs = self._last_obs[agent]
        v_ref = v_ref_from_alpha(u[0], self.v_ref_scaling, route_speed_limit(obs))
        return self._mpcs[agent].act_with_speed(obs, v_ref)

    def step(self, actions):
        physical = {a: self.physical_action(a, actions[a]) for a in self.env.agents}
        obs, rewards, terms, truncs, infos = self.env.step(physical)
        self._last_obs = obs
        return self._policy_obs(obs), rewards, terms, truncs, infos


@dataclass
class TrainConfig:
    """Arguments of ``mabench train`` (each is a CLI flag, except ``scenario_options``)."""

    agent: str = "mpc_rl"  #: "ppo", "mpc_rl" or "mpc_rl_plus"
    scenario: str = "intersection-hard"  #: scenario id to train on
    steps: int = 1_000_000  #: environment steps (agent transitions) in total
    seed: int = 0  #: seed of the policy and the environments
    envs: int = 2  #: parallel environment processes
    controlled_vehicles: int = 1  #: agents per environment sharing the policy
    out: str = "runs/train"  #: run directory
    checkpoint_every: int = 50_000  #: [steps] between resumable saves (at update boundaries)
    hyperparameters: dict[str, Any] = field(default_factory=lambda: dict(PAPER_HYPERPARAMETERS))
    observation_fields: list[str] | None = None  #: policy input (None: the agent's, see AGENTS)
    #: shapes of fields read in an older layout (``PREFIX_SHAPES``), e.g. ``{"navigation": [9]}``
    #: for a run started on observation contract v2 (None: every field as the observation has it)
    observation_shapes: dict[str, list[int]] | None = None
    scenario_options: dict[str, Any] = field(default_factory=dict)  #: overrides passed to mabench.make
    tensorboard: bool = False  #: also write TensorBoard logs to <out>/tb (the CSV holds the same curves)
    rollout: str = "workers"  #: "workers" (mabench.rollout) or "supersuit" (the previous, lockstep path)
    #: options of the MPC under MPC-RL (not the rule's, which are the agent's; ignored for ppo)
    mpc_options: dict[str, Any] = field(default_factory=lambda: dict(TRAIN_MPC_OPTIONS))

    def fields(self) -> list[str]:
        return list(self.observation_fields or _check_agent(self.agent)["observation_fields"])

    def prefix(self) -> dict[str, int]:
        """Fields the policy reads in an older, shorter layout: ``{field: values read}``."""
        return input_prefix(self.fields(), self.observation_shapes)


ROLLOUTS = ("workers", "supersuit")


def _agent_slots(cfg: TrainConfig):
    """One environment copy as agent slots (built in its worker process)."""
    import mabench
    from mabench.scenarios.views import AgentSlots

    par = mabench.make(cfg.scenario, controlled_vehicles=cfg.controlled_vehicles, **cfg.scenario_options)
    return AgentSlots(PolicyActionEnv(par, cfg.agent, cfg.fields(), mpc_options=cfg.mpc_options, prefix=cfg.prefix()))


def make_vec_env(cfg: TrainConfig):
    """Vector env for SB3: ``cfg.envs`` copies (one process each when more than one) x ``k``
    agent slots; :class:`mabench.rollout.ProcVecEnv` or, with ``cfg.rollout == "supersuit"``,
    SuperSuit's.

    Seeding: SB3 calls ``seed(s)`` then ``reset()``; copy i starts from seed s + i, later
    episodes continue each copy's own generator, so a run is reproducible.
    """
    if cfg.rollout not in ROLLOUTS:
        raise MabenchError(f"rollout must be one of {list(ROLLOUTS)}, got {cfg.rollout!r}")
    if cfg.rollout == "workers":
        from functools import partial

        from mabench.rollout import ProcVecEnv

        return ProcVecEnv(partial(_agent_slots, cfg), cfg.envs)
    import mabench
    from mabench.scenarios.views import sb3_vector_env

    par = mabench.make(cfg.scenario, controlled_vehicles=cfg.controlled_vehicles, **cfg.scenario_options)
    env = PolicyActionEnv(par, cfg.agent, cfg.fields(), mpc_options=cfg.mpc_options, prefix=cfg.prefix())
    return sb3_vector_env(env, cfg.envs, num_cpus=cfg.envs if cfg.envs > 1 else 0)


class _Progress:
    """SB3 callback: tqdm bar (steps/s, ETA), outcome counting, CSV rows per update, saves."""

    def __new__(cls, *args, **kwargs):
        from stable_baselines3.common.callbacks import BaseCallback

        class Callback(BaseCallback):
            def __init__(self, cfg, total, start, checkpoint_every, state_extra):
                super().__init__()
                self.cfg, self.run_dir, self.total, self.start, self.every = (
                    cfg,
                    cfg.out,
                    total,
                    start,
                    checkpoint_every,
                )
                self.state_extra = state_extra
                self.outcomes: list[str] = []
                self.returns: list[float] = []
                self.last_save = start
                self.t0 = time.perf_counter()
                self.rollout_t0 = self.t0
                self.steps0 = start
                self.boundary = start  # num_timesteps after the last update (the state a save holds)
                self.update_t0: float | None = None  # when the current update started (None: none running)
                self.update_cpu0: float | None = None
                self.totals = {"rollout_wall_s": 0.0, "update_wall_s": 0.0, "update_cpu_s": 0.0}

            def _on_training_start(self):
                from tqdm import tqdm

                self.bar = tqdm(
                    total=self.total,
                    initial=self.start,
                    unit="step",
                    desc=f"train {os.path.basename(self.run_dir)}",
                    smoothing=0.05,
                    mininterval=2.0,
                )

            def _on_step(self) -> bool:
                n = self.training_env.num_envs
                self.bar.update(n)
                for info in self.locals.get("infos", []):
                    outcome = info.get("outcome")
                    if outcome:
                        self.outcomes.append(outcome)
                        self.returns.append(float(info.get("return", 0.0)))
                return True

            def _on_rollout_end(self) -> None:
                n = len(self.outcomes)
                elapsed = time.perf_counter() - self.rollout_t0
                self.logger.record("rollout/episodes", n)
                self.logger.record("rollout/success_rate", self.outcomes.count("success") / n if n else float("nan"))
                self.logger.record(
                    "rollout/collision_rate", self.outcomes.count("collision") / n if n else float("nan")
                )
                self.logger.record("rollout/mean_return", float(np.mean(self.returns)) if n else float("nan"))
                self.logger.record("time/steps_per_s", (self.num_timesteps - self.steps0) / max(elapsed, 1e-9))
                self.logger.record("time/rollout_s", elapsed)
                self.totals["rollout_wall_s"] += elapsed
                self.outcomes, self.returns = [], []
                self.steps0 = self.num_timesteps
                self.update_t0, self.update_cpu0 = time.perf_counter(), time.process_time()

            def _snapshot(self) -> dict[str, Any]:
                """The state at ``boundary`` (after an update): what Ctrl-C saves, so that a state
                interrupted during an update never holds half-updated weights."""
                import copy

                policy = self.model.policy
                return {
                    "policy": copy.deepcopy(policy.state_dict()),
                    "optimizer": copy.deepcopy(policy.optimizer.state_dict()),
                    "n_updates": int(self.model._n_updates),
                    "rng": rng_states(),
                }

            def restore_snapshot(self) -> None:
                snap = getattr(self, "snapshot", None)
                if snap is None:
                    return
                policy = self.model.policy
                policy.load_state_dict(snap["policy"])
                policy.optimizer.load_state_dict(snap["optimizer"])
                self.model._n_updates = snap["n_updates"]
                set_rng_states(snap["rng"])

            def _on_rollout_start(self) -> None:
                # After an update (or at the start): weights, optimizer and RNGs are consistent
                # with num_timesteps, so this is where a resumable state is saved.
                self.boundary = self.num_timesteps
                self.snapshot = self._snapshot()
                if self.update_t0 is not None:  # the update that just ended (logged with its train/* values)
                    wall, cpu = self._end_update()
                    self.logger.record("time/update_s", wall)
                    self.logger.record("time/update_cpu_s", cpu)
                if self.num_timesteps - self.last_save >= self.every:
                    save_state(self.model, self.cfg, segments=self.state_extra(self.num_timesteps))
                    self.last_save = self.num_timesteps
                self.rollout_t0 = time.perf_counter()

            def _end_update(self) -> tuple[float, float]:
                assert self.update_t0 is not None and self.update_cpu0 is not None  # called while an update runs
                wall, cpu = time.perf_counter() - self.update_t0, time.process_time() - self.update_cpu0
                self.totals["update_wall_s"] += wall
                self.totals["update_cpu_s"] += cpu
                self.update_t0 = None
                return wall, cpu

            def _on_training_end(self) -> None:
                self.boundary = self.num_timesteps
                if self.update_t0 is not None:
                    self._end_update()
                self.bar.close()

        return Callback(*args, **kwargs)


# ---------------------------------------------------------------- resumable state (no pickle)


def _jsonable(value):
    import torch

    if isinstance(value, torch.Tensor):
        return value.item() if value.numel() == 1 else value.tolist()
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    return value


def rng_states() -> dict[str, Any]:
    """The global RNG states SB3 draws from (Python, NumPy, torch), as JSON values."""
    import torch

    py = random.getstate()
    # numpy's stub types get_state() as get_state(legacy=False), a dict; the default is legacy=True, this tuple
    kind, keys, pos, has_gauss, cached = cast("tuple[str, np.ndarray, int, int, float]", np.random.get_state())
    return {
        "python": [py[0], list(py[1]), py[2]],
        "numpy": {
            "kind": kind,
            "keys": keys.tolist(),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached_gaussian": float(cached),
        },
        "torch": torch.get_rng_state().tolist(),
    }


def set_rng_states(states: dict[str, Any]) -> None:
    import torch

    py = states["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = states["numpy"]
    np.random.set_state(
        (n["kind"], np.asarray(n["keys"], dtype=np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    torch.set_rng_state(torch.tensor(states["torch"], dtype=torch.uint8))


def save_state(model, cfg: TrainConfig, num_timesteps: int | None = None, segments: list | None = None) -> str:
    """Write the resumable training state to ``<out>/resume/``; returns the JSON path.

    Tensors (safetensors): ``policy.<name>`` (the SB3 policy's state dict: actor, critic,
    log_std) and ``optimizer.<param index>.<key>`` (Adam's moments and step). JSON: format,
    counters, the run's configuration, the optimizer's param groups, the RNG states and the
    tensors file's sha256. The JSON is replaced last (atomically), so a state is never half new.
    """
    from safetensors.torch import save_file

    from mabench._io import write_atomic, write_json_atomic
    from mabench.provenance import git_commit

    steps = int(model.num_timesteps if num_timesteps is None else num_timesteps)
    directory = os.path.join(cfg.out, STATE_DIR)
    os.makedirs(directory, exist_ok=True)
    tensors = {f"policy.{k}": v.detach().cpu().contiguous().clone() for k, v in model.policy.state_dict().items()}
    opt = model.policy.optimizer.state_dict()
    for index, state in opt["state"].items():
        for key, value in state.items():
            tensors[f"optimizer.{index}.{key}"] = value.detach().cpu().contiguous().clone()
    name = f"state-{steps:010d}.safetensors"
    write_atomic(os.path.join(directory, name), lambda tmp: save_file(tensors, tmp))
    meta = {
        "format": STATE_FORMAT,
        "tensors": name,
        "sha256": sha256(os.path.join(directory, name)),
        "num_timesteps": steps,
        "n_updates": int(model._n_updates),
        "config": {**asdict(cfg), "out": None},
        "n_steps": int(model.n_steps),
        "n_envs": int(model.n_envs),
        "optimizer": {
            "class": type(model.policy.optimizer).__name__,
            "param_groups": _jsonable(opt["param_groups"]),
            "state_keys": {str(i): sorted(s) for i, s in opt["state"].items()},
        },
        "rng": rng_states(),
        "env_seed_on_resume": int(cfg.seed + steps),
        "segments": segments or [],
        "git_commit": git_commit(),
        "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "restores": "policy/value networks, optimizer, num_timesteps, n_updates, hyper-parameters, RNG states "
        "(python, numpy, torch); not the running episodes or the environments' generators: "
        "a resumed run starts new episodes seeded seed + num_timesteps",
    }
    path = os.path.join(directory, "state.json")
    write_json_atomic(path, meta)
    for old in glob.glob(os.path.join(directory, "state-*.safetensors")):
        if os.path.basename(old) != name:
            os.remove(old)
    return path


def read_state(run_dir: str) -> dict[str, Any]:
    """The JSON of a run's resumable state (verified: format and the tensors' hash)."""
    path = os.path.join(run_dir, STATE_DIR, "state.json")
    if not os.path.exists(path):
        hint = (
            " (it has a model.zip: SB3's pickled state, which mabench no longer loads)"
            if os.path.exists(os.path.join(run_dir, "model.zip"))
            else ""
        )
        raise MabenchError(f"--resume {run_dir!r}: no resumable state {path!r}{hint}")
    try:
        with open(path, encoding="utf-8") as fh:
            meta = json.load(fh)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MabenchError(f"--resume {run_dir!r}: {path!r} is damaged (not JSON: {exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != STATE_FORMAT:
        got = meta.get("format") if isinstance(meta, dict) else type(meta).__name__
        raise MabenchError(f"{path!r}: expected format {STATE_FORMAT!r}, got {got!r}")
    missing = [k for k in ("tensors", "sha256", "config") if k not in meta]
    if missing:
        raise MabenchError(f"--resume {run_dir!r}: {path!r} is damaged (it lacks {', '.join(missing)})")
    tensors = os.path.join(run_dir, STATE_DIR, str(meta["tensors"]))
    if not os.path.exists(tensors) or sha256(tensors) != meta["sha256"]:
        raise MabenchError(f"{path!r}: its tensors file {tensors!r} is missing or does not match its sha256")
    return meta


def load_state(model, run_dir: str) -> dict[str, Any]:
    """Restore ``model`` (a freshly built PPO of the same configuration) from ``run_dir``."""
    from safetensors.torch import load_file

    meta = read_state(run_dir)
    tensors = load_file(os.path.join(run_dir, STATE_DIR, meta["tensors"]))
    policy = {k[len("policy.") :]: v for k, v in tensors.items() if k.startswith("policy.")}
    try:
        model.policy.load_state_dict(policy, strict=True)
    except RuntimeError as exc:
        raise MabenchError(f"--resume {run_dir!r}: the saved networks do not fit this configuration: {exc}") from None
    state: dict[int, dict[str, Any]] = {}
    for key, value in tensors.items():
        if key.startswith("optimizer."):
            _, index, name = key.split(".", 2)
            state.setdefault(int(index), {})[name] = value
    groups = meta["optimizer"]["param_groups"]
    for g in groups:
        if "betas" in g:
            g["betas"] = tuple(g["betas"])
    model.policy.optimizer.load_state_dict({"state": state, "param_groups": groups})
    model.num_timesteps = int(meta["num_timesteps"])
    model._n_updates = int(meta["n_updates"])
    set_rng_states(meta["rng"])
    return meta


# ---------------------------------------------------------------- export


def actor_layers(model) -> list[tuple[np.ndarray, np.ndarray]]:
    """The deterministic actor of an SB3 MlpPolicy: policy_net Linear layers + action_net."""
    import torch

    linears = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(model.policy.action_net)
    return [(m.weight.detach().cpu().numpy().copy(), m.bias.detach().cpu().numpy().copy()) for m in linears]


def _throughput(segments: list[dict[str, Any]]) -> tuple[float | None, float | None]:
    """(steps per second over all timed segments, total wall time [s])."""
    timed = [s for s in segments if s.get("wall_time_s") and s.get("steps_done")]
    if not timed:
        return None, None
    wall = float(sum(s["wall_time_s"] for s in timed))
    return float(sum(s["steps_done"] for s in timed)) / wall, wall


def export(
    model,
    cfg: TrainConfig,
    run_dir: str,
    steps: int,
    throughput: float | None,
    segments: list[dict[str, Any]] | None = None,
) -> str:
    import mabench
    from mabench.agents.checkpoint import export_actor, space_meta
    from mabench.agents.mpc.agent import rule_defaults
    from mabench.provenance import git_commit, versions

    spec = _check_agent(cfg.agent)
    obs_space = mabench.make(cfg.scenario, **cfg.scenario_options).observation_space("ego")
    fields = cfg.fields()
    overall, wall = _throughput(segments or [])
    meta = {
        "agent": cfg.agent,
        "scenario": cfg.scenario,
        "steps": int(steps),
        "seed": cfg.seed,
        "envs": cfg.envs,
        "controlled_vehicles": cfg.controlled_vehicles,
        "hyperparameters": cfg.hyperparameters,
        "observation_fields": fields,
        "observation_field_shapes": {
            f: list((cfg.observation_shapes or {}).get(f) or obs_space[f].shape) for f in fields
        },
        "observation_space": space_meta(concat_space(obs_space, fields, cfg.prefix())),
        "action_space": space_meta(action_space_of(cfg.agent)),
        "activation": "tanh",
        **(
            {
                "avoidance": spec["avoidance"],
                "avoidance_options": rule_defaults(spec["avoidance"]),
                "mpc_options": dict(cfg.mpc_options),
                "v_ref_scaling": spec["v_ref_scaling"],
            }
            if cfg.agent != "ppo"
            else {}
        ),
        **({"scenario_options": cfg.scenario_options} if cfg.scenario_options else {}),
        "versions": versions(),
        "git_commit": git_commit(),
        "train_steps_per_s": overall if overall is not None else throughput,
        "train_wall_time_s": wall,
        "train_segments": [
            {
                k: s.get(k)
                for k in (
                    "from_steps",
                    "to_steps",
                    "steps_done",
                    "envs",
                    "rollout",
                    "wall_time_s",
                    "steps_per_s",
                    "git_commit",
                )
            }
            for s in (segments or [])
        ],
    }
    return export_actor(actor_layers(model), os.path.join(run_dir, "policy"), meta)


# ---------------------------------------------------------------- train


def config_from_state(run_dir: str, **changes: Any) -> TrainConfig:
    """The configuration a run was started with (from its resumable state), with ``changes``
    (e.g. ``steps``, ``envs``, ``checkpoint_every``) applied and ``out = run_dir``."""
    saved = dict(read_state(run_dir)["config"])
    missing = [k for k in ("agent", "scenario", "seed") if k not in saved]
    if missing:
        raise MabenchError(
            f"--resume {run_dir!r}: its resumable state is damaged (its config has no {', '.join(missing)}): "
            "--overwrite starts the run again"
        )
    if "observation_shapes" not in saved:  # saved before contract v3: navigation had 9 values
        fields = saved.get("observation_fields") or _check_agent(saved["agent"])["observation_fields"]
        saved["observation_shapes"] = {"navigation": [NAVIGATION_V2_DIM]} if "navigation" in fields else None
    saved.update({k: v for k, v in changes.items() if v is not None})
    saved["out"] = run_dir
    known = {f for f in TrainConfig.__dataclass_fields__}
    return TrainConfig(**{k: v for k, v in saved.items() if k in known})


def _build_model(cfg: TrainConfig, venv):
    from stable_baselines3 import PPO

    from mabench.rollout import WorkerPPO

    hp = cfg.hyperparameters
    per_env = max(1, len(_agents(cfg)) * cfg.envs)
    n_steps = max(hp["n_steps_total"] // per_env, 8)
    policy_kwargs: dict[str, Any] = {"net_arch": {"pi": hp["net_arch"], "vf": hp["net_arch"]}}
    algorithm = PPO
    if cfg.rollout == "workers":
        algorithm = WorkerPPO
        # SB3's Adam (eps 1e-5, its default for PPO) as one fused kernel: the same update rule,
        # a sixth less time per minibatch than the per-tensor loop on [512, 256]
        policy_kwargs["optimizer_kwargs"] = {"eps": 1e-5, "fused": True}
    return algorithm(
        "MlpPolicy",
        venv,
        n_steps=n_steps,
        batch_size=hp["batch_size"],
        n_epochs=hp["n_epochs"],
        learning_rate=hp["learning_rate"],
        gamma=hp["gamma"],
        gae_lambda=hp["gae_lambda"],
        clip_range=hp["clip_range"],
        max_grad_norm=hp["max_grad_norm"],
        ent_coef=hp["ent_coef"],
        policy_kwargs=policy_kwargs,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )


def train(cfg: TrainConfig, resume: bool = False) -> dict[str, Any]:
    """Train (or resume) a run; returns a summary. Writes everything into ``cfg.out``.

    With ``resume=True`` the run's saved state (``<out>/resume/``) is restored and training
    continues to ``cfg.steps`` in total; the saved agent, scenario, seed, agents per environment,
    observation fields and hyper-parameters must match ``cfg`` (:func:`config_from_state` builds
    such a ``cfg``); ``envs`` and ``checkpoint_every`` may change.
    """
    import torch
    from stable_baselines3.common.logger import configure

    _check_agent(cfg.agent)
    if cfg.steps < 1:
        raise MabenchError(f"--steps must be positive, got {cfg.steps}")
    state: dict[str, Any] | None = None
    if resume:
        state = read_state(cfg.out)
        saved = state["config"]
        for key in ("agent", "scenario", "seed", "controlled_vehicles", "hyperparameters", "scenario_options"):
            if saved.get(key) != getattr(cfg, key):
                raise MabenchError(
                    f"--resume {cfg.out!r}: the run has {key} {saved.get(key)!r}, not {getattr(cfg, key)!r}"
                )
        if list(saved.get("observation_fields") or AGENTS[cfg.agent]["observation_fields"]) != cfg.fields():
            raise MabenchError(
                f"--resume {cfg.out!r}: the run reads {saved.get('observation_fields')}, not {cfg.fields()}"
            )
        saved_shapes = config_from_state(cfg.out).observation_shapes
        if input_prefix(cfg.fields(), saved_shapes) != cfg.prefix():
            raise MabenchError(
                f"--resume {cfg.out!r}: the run reads the field shapes {saved_shapes}, not {cfg.observation_shapes}"
            )
    make_out_dir(cfg.out)
    torch.set_num_threads(1)
    venv = make_vec_env(cfg)
    model = _build_model(cfg, venv)
    segments: list[dict[str, Any]] = []
    if resume:
        load_state(model, cfg.out)
        assert state is not None  # read above (resume)
        segments = list(state.get("segments") or [])
        # New episodes for the new segment, still reproducible: seed + steps done so far.
        venv.seed(cfg.seed + int(model.num_timesteps))
    start = int(model.num_timesteps)
    learning = cfg.steps > start  # False: export the saved state only (e.g. --resume DIR --steps 1)
    rollout = int(model.n_steps) * int(model.n_envs)
    ends = start + -(-(cfg.steps - start) // rollout) * rollout if learning else cfg.steps  # whole rollouts
    if learning and (cfg.steps - start) % rollout:
        print(
            f"note: PPO learns in whole rollouts of {rollout} steps ({model.n_steps} x {model.n_envs} environments "
            f"and agents): this run ends at {ends:,} steps, not {cfg.steps:,}",
            file=sys.stderr,
        )
    progress = os.path.join(cfg.out, "progress.csv")
    if not resume:  # a new run (e.g. --overwrite): an earlier run's curve parts must not join its own
        for old in (*_progress_parts(cfg.out), *glob.glob(os.path.join(cfg.out, "events.out.tfevents.*"))):
            os.remove(old)
    if learning and resume:
        # SB3's CSV logger truncates its file: keep the curve so far (read_progress joins the parts)
        keep_progress_until(cfg.out, start)
    segment = {
        "from_steps": start,
        "to_steps": cfg.steps,
        "envs": cfg.envs,
        "rollout": cfg.rollout,  # may change on resume (same steps either way), so recorded per segment
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "git_commit": provenance.git_commit(),  # the code this segment ran (None outside a git checkout)
    }
    t0, cpu0 = time.perf_counter(), time.process_time()

    def with_segment(done: int) -> list[dict[str, Any]]:
        wall = time.perf_counter() - t0
        cpu = {"main_cpu_s": time.process_time() - cpu0, **callback.totals}
        if getattr(venv, "workers_cpu_s", None):
            cpu["env_workers_cpu_s"] = venv.workers_cpu_s
        return segments + [
            {
                **segment,
                "steps_done": done - start,
                "wall_time_s": wall,
                "steps_per_s": (done - start) / wall if wall > 0 else None,
                **cpu,
            }
        ]

    if learning:
        formats = ["csv"] + (["tensorboard"] if cfg.tensorboard else [])
        model.set_logger(configure(cfg.out, formats))
        _write_run_json(cfg, segments + [segment])
    # an SB3 BaseCallback (what _Progress.__new__ returns)
    callback: Any = _Progress(cfg, ends, start, cfg.checkpoint_every, with_segment)
    interrupted = False
    try:
        if learning:
            # With reset_num_timesteps=False SB3 adds the steps already done to total_timesteps:
            # pass what is left, so a resumed run stops at cfg.steps (rounded up to a rollout).
            model.learn(total_timesteps=cfg.steps - start, callback=callback, reset_num_timesteps=False, log_interval=1)
    except KeyboardInterrupt:
        interrupted = True  # Ctrl-C: save the last update's state, export it; --resume continues
        callback.restore_snapshot()  # an update cut short leaves half-updated weights: back to the last one
    finally:
        try:
            venv.close()
        except (Exception, KeyboardInterrupt):
            if not interrupted:
                raise
            # after Ctrl-C: env workers the process group's SIGINT already ended
    done = int(callback.boundary if interrupted else model.num_timesteps)
    elapsed = time.perf_counter() - t0
    if learning:
        segments = with_segment(done)
        _write_run_json(cfg, segments)
    if learning:  # (nothing to train: the saved state stays as it is, the policy is exported again)
        with _signals.deferred():  # a second Ctrl-C must not cut the save that keeps the steps trained
            save_state(model, cfg, num_timesteps=done, segments=segments)
    throughput = segments[-1]["steps_per_s"] if learning and done > start else None
    if throughput is None:  # export only: report the run's own measured throughput
        rates = read_progress(cfg.out).get("time/steps_per_s") if os.path.exists(progress) else None
        throughput = float(np.nanmean(rates)) if rates is not None and np.isfinite(rates).any() else None
    with _signals.deferred():
        policy = export(model, cfg, cfg.out, done, throughput, segments)
    return {
        "run_dir": cfg.out,
        "steps": done,
        "steps_trained": done - start,  # 0: the run was already at cfg.steps (the policy is exported again)
        "policy": policy,
        "steps_per_s": throughput,
        "wall_time_s": elapsed,
        "interrupted": interrupted,
        "state": os.path.join(cfg.out, STATE_DIR, "state.json"),
    }


def _write_run_json(cfg: TrainConfig, segments: list[dict[str, Any]]) -> None:
    from mabench._io import write_json_atomic

    write_json_atomic(os.path.join(cfg.out, "run.json"), {**asdict(cfg), "segments": segments})


def _agents(cfg: TrainConfig) -> list[str]:
    return ["ego"] + [f"agent_{i}" for i in range(1, cfg.controlled_vehicles)]


STEPS_COLUMN = "time/total_timesteps"  #: the progress column of the steps done at each update


def _progress_parts(run_dir: str) -> list[str]:
    """A run's progress files in the order they were written: the resumed segments' parts
    (``progress.<steps>.csv``), then ``progress.csv``."""
    parts = sorted(glob.glob(os.path.join(run_dir, "progress.*.csv")))
    path = os.path.join(run_dir, "progress.csv")
    return parts + ([path] if os.path.exists(path) else [])


def _part_steps(part: str) -> float:
    """The steps a resumed segment started from, for its earlier part ``progress.<steps>.csv``
    (inf for ``progress.csv``): rows past it were done again by that segment."""
    stem = os.path.basename(part)[len("progress.") : -len(".csv")]
    return float(stem) if stem.isdigit() else np.inf


def _number(value) -> float:
    return float(value) if value not in (None, "") else np.nan


def _progress_rows(run_dir: str) -> list[dict[str, float]]:
    """Every row of a run's progress files, as numbers (NaN for a missing value). A row that is
    not numbers (the last line of a file that a kill cut short) is skipped with a warning, and so
    is a row of an earlier part past the steps the next segment resumed from (parts written before
    ``keep_progress_until`` cut them there)."""
    rows, bad = [], []
    for part in _progress_parts(run_dir):
        try:
            with open(part, encoding="utf-8", newline="") as fh:
                text = fh.read()
            lines = text.splitlines(keepends=True)
            if lines and not lines[-1].endswith("\n") and len(lines) > 1:
                bad.append(f"{os.path.basename(part)}:{len(lines)}")  # a kill cut the last row short
                lines = lines[:-1]
            raw = list(csv.DictReader(lines))
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise MabenchError(f"cannot read {part!r}: {exc}") from None
        upto = _part_steps(part)
        for number, r in enumerate(raw, 2):
            try:
                row = {k: _number(v) for k, v in r.items() if k is not None}
            except (TypeError, ValueError):
                bad.append(f"{os.path.basename(part)}:{number}")
                continue
            if row.get(STEPS_COLUMN, -np.inf) > upto:
                continue  # an update after the save the next segment resumed from: done again there
            rows.append(row)
    if bad:
        print(f"warning: {run_dir}: progress rows that are not numbers skipped ({', '.join(bad[:5])})", file=sys.stderr)
    return rows


def keep_progress_until(run_dir: str, steps: int) -> None:
    """Before a resumed segment from ``steps``: the rows of every progress file up to ``steps``
    (those past it came from updates after the last save, which the resumed run does again),
    each update once, go into ``progress.<steps>.csv`` and the other parts are removed."""
    parts = _progress_parts(run_dir)
    if not parts:
        return
    rows, seen = [], set()
    for r in _progress_rows(run_dir):
        at = r.get(STEPS_COLUMN, np.nan)
        if np.isfinite(at) and (at > steps or at in seen):
            continue
        seen.add(at)
        rows.append(r)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    target = os.path.join(run_dir, f"progress.{steps:010d}.csv")

    def write(tmp):
        with open(tmp, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if not np.isfinite(r.get(k, np.nan)) else repr(r[k])) for k in keys})

    from mabench._io import write_atomic

    write_atomic(target, write)
    for part in parts:
        if os.path.abspath(part) != os.path.abspath(target):
            os.remove(part)


def read_progress(run_dir: str) -> dict[str, np.ndarray]:
    """Columns of a run's ``progress.csv`` as float arrays (missing values are NaN)."""
    if not os.path.exists(os.path.join(run_dir, "progress.csv")) and not _progress_parts(run_dir):
        raise MabenchError(f"{run_dir!r} has no progress.csv (is it a `mabench train` run directory?)")
    rows = _progress_rows(run_dir)
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return {k: np.array([r.get(k, np.nan) for r in rows]) for k in keys}
