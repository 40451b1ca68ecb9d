"""Training throughput of ``mabench train`` against a plain single-process SB3 PPO loop, in one run.

    python benchmarks/bench_train.py                          # anchor, ppo, mpc_rl; 16,384 steps; 2 rounds
    python benchmarks/bench_train.py --steps 8192 --rounds 3 --extra ppo-supersuit mpc_rl-supersuit ppo-envs1

Variants (each in its own fresh process, taken round-robin so that a change of the machine's
load hits all of them; ratios are against the anchor of the same round):

- ``anchor``: the plain loop. ``gymnasium`` env of the scenario's ego reading ``features`` +
  ``navigation`` and acting [a, delta] in normalised units (``PolicyActionEnv("ppo")``, the
  same env ``mabench train --agent ppo`` steps), ``DummyVecEnv`` + ``Monitor`` (SB3's
  ``make_vec_env``), ``PPO("MlpPolicy", ...)`` with the paper's hyper-parameters (n_steps 4096,
  batch 64, 10 epochs, lr 1e-4, [512, 256]) and ``torch.set_num_threads(1)`` (faster than
  torch's default of one thread per core on this machine: see the output of ``--threads``);
- ``ppo``, ``mpc_rl``: ``python -m mabench train --agent ppo|mpc_rl --envs 2`` (the default
  ``--rollout workers``);
- extras: ``ppo-supersuit`` / ``mpc_rl-supersuit`` (``--rollout supersuit``, the previous
  path: SuperSuit's vector env and SB3's lockstep loop), ``ppo-envs1`` (``--envs 1``),
  ``mpc_rl-warm`` (the MPC always warm-started, as before ``cold_start_jump``:
  ``--mpc-option cold_start_jump=none``).

All on ``--scenario`` (default intersection-hard), seed 0, ``--steps`` environment steps each.
Figures per run [steps/s]:

- ``train``: steps / wall time of the training loop (``mabench train``'s segment: after the env
  and the model are built, to the end of the last update);
- ``total``: steps / wall time of the whole process (imports, worker start-up, MPC build);
- ``model``: steps / the time the same run would take on ``os.cpu_count()`` cores of its own,
  from its measured CPU times (updates: their CPU time, one thread; rollouts: the CPU time of the
  main process and the env workers spread over min(cores, processes) cores, at least the
  busiest worker's; not given for SuperSuit's workers, whose CPU time is not reported, nor does
  the formula describe their lockstep). On a shared machine the kernel's fair scheduler decides how many cores a
  run gets (with autogroup: one session's share, however many processes it has), which caps a
  parallel run at that share; this figure says what the run's work allows;

with the rollout / update split (wall; CPU of the update), CPU per step (all the run's processes,
start-up included), the cores the run's processes got and the load of the rest of the machine while it ran
(``others`` = cores busy with other processes, from /proc/stat minus ours). Printed per round,
then the median of the rounds, then the ratios to the anchor.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
HP = {
    "n_steps": 4096,
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 1e-4,
    "gamma": 0.99,
    "gae_lambda": 0.95,
    "clip_range": 0.2,
    "max_grad_norm": 0.5,
    "ent_coef": 0.0,
}
METRICS = ("train_steps_per_s", "total_steps_per_s", "model_steps_per_s")
VARIANTS = {
    "anchor": None,
    "ppo": ["--agent", "ppo", "--envs", "2"],
    "mpc_rl": ["--agent", "mpc_rl", "--envs", "2"],
    "ppo-supersuit": ["--agent", "ppo", "--envs", "2", "--rollout", "supersuit"],
    "mpc_rl-supersuit": ["--agent", "mpc_rl", "--envs", "2", "--rollout", "supersuit"],
    "ppo-envs1": ["--agent", "ppo", "--envs", "1"],
    "mpc_rl-envs1": ["--agent", "mpc_rl", "--envs", "1"],
    "mpc_rl-warm": ["--agent", "mpc_rl", "--envs", "2", "--mpc-option", "cold_start_jump=none"],
}


def run_anchor(scenario: str, steps: int, seed: int, threads: int) -> dict:
    """The plain single-process SB3 loop (runs in its own process: ``--run-anchor``)."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import mabench
    from mabench.training import PolicyActionEnv

    class Ego(gym.Env):
        """The ego of the scenario: features + navigation in, normalised [a, delta] out."""

        def __init__(self):
            self.env = PolicyActionEnv(mabench.make(scenario), "ppo")
            self.observation_space = self.env.observation_space("ego")
            self.action_space = self.env.action_space("ego")

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            obs, infos = self.env.reset(seed=seed, options=options)
            return obs["ego"], infos["ego"]

        def step(self, action):
            obs, rewards, terms, truncs, infos = self.env.step({"ego": action})
            return obs["ego"], float(rewards["ego"]), bool(terms["ego"]), bool(truncs["ego"]), infos["ego"]

    class Split(BaseCallback):
        """Wall and CPU time of the rollouts and of the updates."""

        def __init__(self):
            super().__init__()
            self.totals = {"rollout_wall_s": 0.0, "update_wall_s": 0.0, "update_cpu_s": 0.0}
            self.mark = None

        def _close_update(self):
            if self.mark is not None:
                self.totals["update_wall_s"] += time.perf_counter() - self.mark[0]
                self.totals["update_cpu_s"] += time.process_time() - self.mark[1]
                self.mark = None

        def _on_rollout_start(self):
            self._close_update()
            self.rollout_t0 = time.perf_counter()

        def _on_step(self):
            return True

        def _on_rollout_end(self):
            self.totals["rollout_wall_s"] += time.perf_counter() - self.rollout_t0
            self.mark = (time.perf_counter(), time.process_time())

        def _on_training_end(self):
            self._close_update()

    torch.set_num_threads(threads)
    t0 = time.perf_counter()
    venv = make_vec_env(Ego, n_envs=1, seed=seed)
    model = PPO(
        "MlpPolicy",
        venv,
        **HP,
        policy_kwargs={"net_arch": {"pi": [512, 256], "vf": [512, 256]}},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    split = Split()
    t1, c1 = time.perf_counter(), time.process_time()
    model.learn(steps, callback=split)
    venv.close()
    t2, c2 = time.perf_counter(), time.process_time()
    return {
        "steps": int(model.num_timesteps),
        "setup_s": t1 - t0,
        "wall_time_s": t2 - t1,
        "main_cpu_s": c2 - c1,
        **split.totals,
        "mean_return": float(np.mean([e["r"] for e in model.ep_info_buffer])) if model.ep_info_buffer else None,
    }


def _cpu_jiffies() -> tuple[int, int]:
    """(busy, total) jiffies of the whole machine."""
    with open("/proc/stat") as fh:
        values = [int(v) for v in fh.readline().split()[1:]]
    idle = values[3] + values[4]  # idle + iowait
    total = sum(values[:8])
    return total - idle, total


def run_variant(name: str, scenario: str, steps: int, seed: int, threads: int) -> dict:
    """One variant in a fresh process: timings, CPU, the machine's other load."""
    hz = os.sysconf("SC_CLK_TCK")
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        if VARIANTS[name] is None:
            cmd = [
                sys.executable,
                __file__,
                "--run-anchor",
                "--scenario",
                scenario,
                "--steps",
                str(steps),
                "--seed",
                str(seed),
                "--threads",
                str(threads),
                "--json",
                os.path.join(tmp, "anchor.json"),
            ]
        else:
            cmd = [
                sys.executable,
                "-m",
                "mabench",
                "train",
                *VARIANTS[name],
                "--scenario",
                scenario,
                "--steps",
                str(steps),
                "--seed",
                str(seed),
                "--out",
                os.path.join(tmp, "run"),
                "--checkpoint-every",
                str(10**9),
            ]
        env = {**os.environ, "SDL_VIDEODRIVER": "dummy"}
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        busy0, total0 = _cpu_jiffies()
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        busy1, total1 = _cpu_jiffies()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise SystemExit(f"{name} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
        if VARIANTS[name] is None:
            with open(os.path.join(tmp, "anchor.json")) as fh:
                segment = {**json.load(fh), "env_workers_cpu_s": []}
            done = segment["steps"]
        else:
            with open(os.path.join(tmp, "run", "run.json")) as fh:
                segment = json.load(fh)["segments"][-1]
            done = segment["steps_done"]
    cores = os.cpu_count() or 1
    machine_busy = (busy1 - busy0) / hz  # [cpu s] all processes
    train_s = segment["wall_time_s"]
    workers = list(segment.get("env_workers_cpu_s") or [])
    update_cpu = segment["update_cpu_s"]
    rollout_cpu = segment["main_cpu_s"] - update_cpu + sum(workers)
    # CPU-time model of the same run on `cores` cores of its own: the updates take their CPU
    # time (one thread); the rollout's work spreads over the processes (main + workers) up to
    # `cores` at once, and takes at least the busiest worker's time.
    parallel = min(cores, 1 + len(workers)) if workers else 1
    model_s = update_cpu + max(rollout_cpu / parallel, max(workers, default=0.0))
    if not workers and segment.get("envs", 1) > 1:
        model_s = None  # worker processes whose CPU time the run does not report (SuperSuit's)
    return {
        "variant": name,
        "steps": done,
        "train_steps_per_s": done / train_s,
        "total_steps_per_s": done / wall,
        "wall_s": wall,
        "train_s": train_s,
        "cpu_s": cpu,
        "cpu_cores_used": cpu / wall,
        "others_cores": max(machine_busy - cpu, 0.0) / wall,
        "machine_cores": cores,
        "loadavg_1min": [load0, os.getloadavg()[0]],
        "rollout_wall_s": segment["rollout_wall_s"],
        "update_wall_s": segment["update_wall_s"],
        "update_cpu_s": update_cpu,
        "rollout_cpu_s": rollout_cpu,
        "workers_cpu_s": workers,
        "cpu_ms_per_step": 1e3 * cpu / done,
        "model_steps_per_s": done / model_s if model_s else float("nan"),
    }


def _median(values) -> float:
    values = [v for v in values if v == v]  # without NaN (no model figure)
    return statistics.median(values) if values else float("nan")


def _fmt(r: dict) -> str:
    return (
        f"{r['variant']:<17} train {r['train_steps_per_s']:5.0f}  total {r['total_steps_per_s']:5.0f}  "
        f"model {r['model_steps_per_s']:5.0f} steps/s | rollout {r['rollout_wall_s']:5.1f} s, update {r['update_wall_s']:4.1f} s "
        f"(cpu {r['update_cpu_s']:4.1f}); cpu/step {r['cpu_ms_per_step']:.2f} ms"
        f"{' (workers ' + ', '.join(f'{w:.1f}' for w in r['workers_cpu_s']) + ' s)' if r['workers_cpu_s'] else ''}; "
        f"process cpu {r['cpu_cores_used']:.2f} cores, others {r['others_cores']:.2f} cores, "
        f"load {r['loadavg_1min'][0]:.1f}->{r['loadavg_1min'][1]:.1f}"
    )


def thread_check() -> str:
    """Time one PPO update (2 epochs) on random data with torch's 1 and 2 threads."""
    code = r"""
import sys, time, numpy as np, torch, gymnasium as gym
from stable_baselines3 import PPO
class E(gym.Env):
    observation_space = gym.spaces.Box(-np.inf, np.inf, (95,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    def reset(self, seed=None, options=None): return np.zeros(95, np.float32), {}
    def step(self, a): return np.zeros(95, np.float32), 0.0, False, False, {}
torch.set_num_threads(int(sys.argv[1]))
m = PPO("MlpPolicy", E(), n_steps=4096, batch_size=64, n_epochs=2, policy_kwargs={"net_arch": {"pi": [512, 256], "vf": [512, 256]}}, device="cpu", seed=0)
m._setup_learn(4096, None)
b = m.rollout_buffer
b.observations[:] = np.random.randn(*b.observations.shape); b.actions[:] = np.random.randn(*b.actions.shape)
b.pos, b.full = b.buffer_size, True
b.compute_returns_and_advantage(torch.zeros(1), np.zeros(1, bool))
t = time.perf_counter(); m.train(); print((time.perf_counter() - t) / 128 * 1e3)
"""
    out = []
    for threads in (1, 2):
        res = subprocess.run([sys.executable, "-c", code, str(threads)], stdout=subprocess.PIPE, text=True, check=True)
        out.append(f"{threads} thread(s) {float(res.stdout.strip()):.2f} ms")
    return "PPO update, per minibatch of 64 on [512, 256] (2 epochs of a 4096-step buffer): " + ", ".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="intersection-hard")
    ap.add_argument("--steps", type=int, default=16384)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1, help="torch threads of the anchor")
    ap.add_argument("--variants", nargs="+", default=["anchor", "ppo", "mpc_rl"], choices=list(VARIANTS))
    ap.add_argument("--extra", nargs="*", default=[], choices=list(VARIANTS), help="more variants after the main ones")
    ap.add_argument("--no-thread-check", action="store_true")
    ap.add_argument("--out", default=None, help="also write the results (text) here")
    ap.add_argument("--run-anchor", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.run_anchor:
        with open(args.json, "w") as fh:
            json.dump(run_anchor(args.scenario, args.steps, args.seed, args.threads), fh)
        return

    variants = list(dict.fromkeys(args.variants + args.extra))
    if "anchor" not in variants:
        variants.insert(0, "anchor")
    lines: list[str] = []

    def say(line: str = "") -> None:
        print(line, flush=True)
        lines.append(line)

    say(
        f"bench_train: {args.scenario}, {args.steps} steps per run, seed {args.seed}, {args.rounds} round(s), "
        f"{os.cpu_count()} CPUs, {time.strftime('%Y-%m-%d %H:%M:%S')}"
    )
    say(
        f"git {subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=REPO, stdout=subprocess.PIPE, text=True).stdout.strip()}"
        f"{' (+ uncommitted changes)' if subprocess.run(['git', 'diff', '--quiet', 'HEAD', '--', 'mabench'], cwd=REPO).returncode else ''}"
    )
    if not args.no_thread_check:
        say(thread_check())
    results: dict[str, list[dict]] = {v: [] for v in variants}
    for r in range(args.rounds):
        say(f"round {r + 1}")
        for v in variants:
            res = run_variant(v, args.scenario, args.steps, args.seed, args.threads)
            results[v].append(res)
            say("  " + _fmt(res))
        anchor = results["anchor"][-1]
        say(
            "  ratios to this round's anchor (train / total / model): "
            + ", ".join(
                f"{v} " + " / ".join(f"{results[v][-1][m] / anchor[m]:.2f}x" for m in METRICS)
                for v in variants
                if v != "anchor"
            )
        )
    say(f"median of {args.rounds} round(s) [steps/s]:")
    for v in variants:
        rs = results[v]
        say(
            f"  {v:<17} "
            + "  ".join(f"{m.split('_')[0]} {_median(x[m] for x in rs):5.0f}" for m in METRICS)
            + f"  cpu/step {_median(x['cpu_ms_per_step'] for x in rs):.2f} ms; process cpu "
            f"{statistics.median(x['cpu_cores_used'] for x in rs):.2f} cores, others {statistics.median(x['others_cores'] for x in rs):.2f} cores"
        )
    say("ratios to the anchor of the same round, median (each round):")
    for v in variants:
        if v == "anchor":
            continue
        parts = []
        for m in METRICS:
            ratios = [x[m] / a[m] for x, a in zip(results[v], results["anchor"])]
            parts.append(f"{m.split('_')[0]} {_median(ratios):.2f}x ({', '.join(f'{x:.2f}' for x in ratios)})")
        say(f"  {v:<17} " + "   ".join(parts))
    if args.out:
        pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "a") as fh:
            fh.write("\n".join(lines) + "\n\n")


if __name__ == "__main__":
    main()
