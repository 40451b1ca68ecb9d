"""Training PPO and MPC-RL policies with stable-baselines3 (paper Table III, SPEC section 3).

The scenario's ParallelEnv is wrapped so each agent observes its 86-dim ``features`` and acts
in normalised units (``ppo``: [a, delta] in [-1, 1]^2; ``mpc_rl``: alpha in [-1, 1], turned
into a reference speed that the MPC, collision avoidance on, tracks inside the environment
step), then turned into an SB3 vector env with SuperSuit (``pettingzoo_env_to_vec_env_v1``
and ``concat_vec_envs_v1``), so ``controlled_vehicles=k`` trains one shared policy on k
agents at once.

A run directory holds: ``model.zip`` (resumable SB3 state, pickled: for resuming only),
``progress.csv`` (one row per update: losses, entropy, mean return, success rate, steps/s),
``tb/`` (TensorBoard), ``run.json`` (the run's arguments and budget) and the exported
``policy.safetensors`` + ``policy.json`` (loads without unpickling, see
:mod:`mabench.agents.checkpoint`).
"""
from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.wrappers import BaseParallelWrapper

from mabench.agents.learned import MPC_RL_ACTION_SPACE, PPO_ACTION_SPACE, V_MAX
from mabench.errors import MabenchError
from mabench.scenarios.base import ACTION_HIGH

#: SB3 PPO hyper-parameters of the paper (Table III)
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


class PolicyActionEnv(BaseParallelWrapper):
    """ParallelEnv in the policy's units: observation = ``features``, action normalised.

    For ``mpc_rl`` each agent has its own MPC (warm start and conflict memory are per car).
    """

    def __init__(self, env, agent: str, mpc_options: dict[str, Any] | None = None):
        super().__init__(env)
        if agent not in ("ppo", "mpc_rl"):
            raise MabenchError(f"training supports agents 'ppo' and 'mpc_rl', got {agent!r}")
        self.kind = agent
        self._obs_spaces = {a: env.observation_space(a)["features"] for a in env.possible_agents}
        space = MPC_RL_ACTION_SPACE if agent == "mpc_rl" else PPO_ACTION_SPACE
        self._act_spaces = {a: space for a in env.possible_agents}
        self._mpcs = {}
        if agent == "mpc_rl":
            from mabench.agents.mpc import make_mpc

            self._mpcs = {a: make_mpc(**(mpc_options or {})) for a in env.possible_agents}
        self._last_obs: dict = {}
        self.v_max = V_MAX

    def observation_space(self, agent):
        return self._obs_spaces[agent]

    def action_space(self, agent):
        return self._act_spaces[agent]

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        for agent_id, mpc in self._mpcs.items():
            mpc.reset(agent_id, seed)
        self._last_obs = obs
        return {a: o["features"] for a, o in obs.items()}, infos

    def physical_action(self, agent: str, action) -> np.ndarray:
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if self.kind == "ppo":
            return u * ACTION_HIGH
        v_ref = self.v_max * (u[0] + 1.0) / 2.0
        return self._mpcs[agent].act_with_speed(self._last_obs[agent], v_ref)

    def step(self, actions):
        physical = {a: self.physical_action(a, actions[a]) for a in self.env.agents}
        obs, rewards, terms, truncs, infos = self.env.step(physical)
        self._last_obs = obs
        return {a: o["features"] for a, o in obs.items()}, rewards, terms, truncs, infos


@dataclass
class TrainConfig:
    """Arguments of ``mabench train`` (each is a CLI flag)."""

    agent: str = "mpc_rl"  #: "mpc_rl" or "ppo"
    scenario: str = "intersection-hard"  #: scenario id to train on
    steps: int = 1_000_000  #: environment steps (agent transitions) in total
    seed: int = 0  #: seed of the policy and the environments
    envs: int = 2  #: parallel environment processes
    controlled_vehicles: int = 1  #: agents per environment sharing the policy
    out: str = "runs/train"  #: run directory
    checkpoint_every: int = 50_000  #: [steps] between resumable saves
    hyperparameters: dict[str, Any] = field(default_factory=lambda: dict(PAPER_HYPERPARAMETERS))


def make_vec_env(cfg: TrainConfig):
    """SuperSuit vector env for SB3: ``cfg.envs`` copies (processes) x ``k`` agent slots.

    Seeding: SB3 calls ``seed(s)`` then ``reset()``; copy i starts from seed s + i, later
    episodes continue each copy's own generator, so a run is reproducible.
    """
    import supersuit as ss
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    import mabench
    from mabench.scenarios.views import vector_env

    class SeededVecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 wrapper forwards ``seed`` to a vector env that has none."""

        _pending_seed = None

        def seed(self, seed=None):
            self._pending_seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def reset(self, seed=None, options=None):
            seed, self._pending_seed = (seed if seed is not None else self._pending_seed), None
            observations, self.reset_infos = self.venv.reset(seed=seed)
            return observations

    env = PolicyActionEnv(mabench.make(cfg.scenario, controlled_vehicles=cfg.controlled_vehicles), cfg.agent)
    vec = vector_env(env)
    num_cpus = cfg.envs if cfg.envs > 1 else 0
    return SeededVecEnv(ss.concat_vec_envs_v1(vec, cfg.envs, num_cpus=num_cpus, base_class="gymnasium"))


class _Progress:
    """SB3 callback: tqdm bar (steps/s, ETA), outcome counting, CSV rows per update, saves."""

    def __new__(cls, *args, **kwargs):
        from stable_baselines3.common.callbacks import BaseCallback

        class Callback(BaseCallback):
            def __init__(self, run_dir, total, start, checkpoint_every):
                super().__init__()
                self.run_dir, self.total, self.start, self.every = run_dir, total, start, checkpoint_every
                self.outcomes: list[str] = []
                self.returns: list[float] = []
                self.last_save = start
                self.t0 = time.perf_counter()
                self.rollout_t0 = self.t0
                self.steps0 = start

            def _on_training_start(self):
                from tqdm import tqdm

                self.bar = tqdm(total=self.total, initial=self.start, unit="step", desc=f"train {os.path.basename(self.run_dir)}", smoothing=0.05, mininterval=2.0)

            def _on_step(self) -> bool:
                n = self.training_env.num_envs
                self.bar.update(n)
                for info in self.locals.get("infos", []):
                    outcome = info.get("outcome")
                    if outcome:
                        self.outcomes.append(outcome)
                        self.returns.append(float(info.get("return", 0.0)))
                if self.num_timesteps - self.last_save >= self.every:
                    save_model(self.model, self.run_dir)
                    self.last_save = self.num_timesteps
                return True

            def _on_rollout_end(self) -> None:
                n = len(self.outcomes)
                elapsed = time.perf_counter() - self.rollout_t0
                self.logger.record("rollout/episodes", n)
                self.logger.record("rollout/success_rate", self.outcomes.count("success") / n if n else float("nan"))
                self.logger.record("rollout/collision_rate", self.outcomes.count("collision") / n if n else float("nan"))
                self.logger.record("rollout/mean_return", float(np.mean(self.returns)) if n else float("nan"))
                self.logger.record("time/steps_per_s", (self.num_timesteps - self.steps0) / max(elapsed, 1e-9))
                self.outcomes, self.returns = [], []
                self.steps0 = self.num_timesteps

            def _on_rollout_start(self) -> None:
                self.rollout_t0 = time.perf_counter()

            def _on_training_end(self) -> None:
                self.bar.close()

        return Callback(*args, **kwargs)


def save_model(model, run_dir: str) -> None:
    tmp = os.path.join(run_dir, "model.tmp.zip")
    model.save(tmp)
    os.replace(tmp, os.path.join(run_dir, "model.zip"))


def actor_layers(model) -> list[tuple[np.ndarray, np.ndarray]]:
    """The deterministic actor of an SB3 MlpPolicy: policy_net Linear layers + action_net."""
    import torch

    linears = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(model.policy.action_net)
    return [(m.weight.detach().cpu().numpy().copy(), m.bias.detach().cpu().numpy().copy()) for m in linears]


def export(model, cfg: TrainConfig, run_dir: str, steps: int, throughput: float | None) -> str:
    from mabench.agents.checkpoint import export_actor, space_meta
    from mabench.evaluation.runner import git_commit, versions

    import mabench

    features_space = mabench.make(cfg.scenario).observation_space("ego")["features"]
    action_space = MPC_RL_ACTION_SPACE if cfg.agent == "mpc_rl" else PPO_ACTION_SPACE
    meta = {
        "agent": cfg.agent,
        "scenario": cfg.scenario,
        "steps": int(steps),
        "seed": cfg.seed,
        "envs": cfg.envs,
        "controlled_vehicles": cfg.controlled_vehicles,
        "hyperparameters": cfg.hyperparameters,
        "observation_space": space_meta(features_space),
        "action_space": space_meta(action_space),
        "activation": "tanh",
        "versions": versions(),
        "git_commit": git_commit(),
        "train_steps_per_s": throughput,
    }
    return export_actor(actor_layers(model), os.path.join(run_dir, "policy"), meta)


def train(cfg: TrainConfig, resume: bool = False) -> dict[str, Any]:
    """Train (or resume) a run; returns a summary. Writes everything into ``cfg.out``."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure

    if cfg.steps < 1:
        raise MabenchError(f"--steps must be positive, got {cfg.steps}")
    os.makedirs(cfg.out, exist_ok=True)
    torch.set_num_threads(1)
    hp = cfg.hyperparameters
    per_env = max(1, len(_agents(cfg)) * cfg.envs)
    n_steps = max(hp["n_steps_total"] // per_env, 8)
    venv = make_vec_env(cfg)
    model_path = os.path.join(cfg.out, "model.zip")
    if resume:
        if not os.path.exists(model_path):
            raise MabenchError(f"--resume {cfg.out!r}: no model.zip to resume from")
        model = PPO.load(model_path, env=venv, device="cpu")
        # New episodes for the new segment, still reproducible: seed + steps done so far.
        venv.seed(cfg.seed + int(model.num_timesteps))
    else:
        model = PPO(
            "MlpPolicy", venv, n_steps=n_steps, batch_size=hp["batch_size"], n_epochs=hp["n_epochs"],
            learning_rate=hp["learning_rate"], gamma=hp["gamma"], gae_lambda=hp["gae_lambda"],
            clip_range=hp["clip_range"], max_grad_norm=hp["max_grad_norm"], ent_coef=hp["ent_coef"],
            policy_kwargs={"net_arch": {"pi": hp["net_arch"], "vf": hp["net_arch"]}},
            seed=cfg.seed, device="cpu", verbose=0,
        )
    start = int(model.num_timesteps)
    learning = cfg.steps > start  # False: export the saved model only (e.g. --resume DIR --steps 1)
    progress = os.path.join(cfg.out, "progress.csv")
    if learning and resume and os.path.exists(progress):
        # SB3's CSV logger truncates its file: keep each segment (read_progress joins them).
        os.replace(progress, os.path.join(cfg.out, f"progress.{start:010d}.csv"))
    if learning:
        model.set_logger(configure(cfg.out, ["csv", "tensorboard"] if _has_tensorboard() else ["csv"]))
        run_json = os.path.join(cfg.out, "run.json")
        segments = []
        if resume and os.path.exists(run_json):
            with open(run_json) as fh:
                segments = json.load(fh).get("segments", [])
        segments.append({"from_steps": start, "to_steps": cfg.steps, "envs": cfg.envs,
                         "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        with open(run_json, "w") as fh:
            json.dump({**asdict(cfg), "segments": segments}, fh, indent=1)
    callback = _Progress(cfg.out, cfg.steps, start, cfg.checkpoint_every)
    t0 = time.perf_counter()
    interrupted = False
    try:
        if learning:
            # With reset_num_timesteps=False SB3 adds the steps already done to total_timesteps:
            # pass what is left, so a resumed run stops at cfg.steps (rounded up to a rollout).
            model.learn(total_timesteps=cfg.steps - start, callback=callback, reset_num_timesteps=False, log_interval=1)
    except KeyboardInterrupt:
        interrupted = True  # Ctrl-C: save, export what there is; --resume continues
    finally:
        save_model(model, cfg.out)
        venv.close()
    elapsed = time.perf_counter() - t0
    done = int(model.num_timesteps)
    throughput = (done - start) / elapsed if done > start else None
    if throughput is None:  # export only: report the run's own measured throughput
        rates = read_progress(cfg.out).get("time/steps_per_s")
        throughput = float(np.nanmean(rates)) if rates is not None and np.isfinite(rates).any() else None
    policy = export(model, cfg, cfg.out, done, throughput)
    return {"run_dir": cfg.out, "steps": done, "policy": policy, "steps_per_s": throughput, "wall_time_s": elapsed,
            "interrupted": interrupted}


def _agents(cfg: TrainConfig) -> list[str]:
    return ["ego"] + [f"agent_{i}" for i in range(1, cfg.controlled_vehicles)]


def _has_tensorboard() -> bool:
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return False
    return True


def read_progress(run_dir: str) -> dict[str, np.ndarray]:
    """Columns of a run's ``progress.csv`` as float arrays (missing values are NaN)."""
    import glob

    path = os.path.join(run_dir, "progress.csv")
    if not os.path.exists(path):
        raise MabenchError(f"{run_dir!r} has no progress.csv (is it a `mabench train` run directory?)")
    rows = []
    for part in sorted(glob.glob(os.path.join(run_dir, "progress.*.csv"))) + [path]:  # resumed segments first
        with open(part) as fh:
            rows += list(csv.DictReader(fh))
    keys = list(dict.fromkeys(k for r in rows for k in r))
    return {k: np.array([float(r[k]) if r.get(k) not in (None, "") else np.nan for r in rows]) for k in keys}
