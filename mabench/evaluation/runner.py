"""Run an agent on a scenario for many seeded episodes, in one or several processes.

Episode i uses seed ``base_seed + i``: the scenario is reset with it and every agent is
reset with it, so an episode's outcome depends on its seed only, never on the worker that
ran it or on the episodes run before it (results are identical for any ``workers``).
Agent compute time is measured around ``act`` only.
"""
from __future__ import annotations

import json
import os
import platform
import signal
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

import numpy as np

from mabench.agents.checkpoint import describe
from mabench.errors import MabenchError
from mabench.evaluation.marl import format_joint, joint_stats
from mabench.evaluation.stats import timing_summary, wilson
from mabench.scenarios.base import OUTCOMES

RESULT_OUTCOMES = (*OUTCOMES, "error")  #: every outcome a record can have, in the scenario's decision order
RUN_SCHEMA = "mabench.run/3"  #: /2: counts and rates carry ``wrong_exit``; /3: ``agents`` (per controlled car) and ``joint``
PACKAGES = ("mabench", "highway-env", "pettingzoo", "gymnasium", "numpy", "casadi", "stable-baselines3", "torch")


@dataclass(frozen=True)
class RunSpec:
    """What to run. ``traffic_agent`` drives agents other than the ego (default: ``agent``)."""

    agent: str
    scenario: str
    episodes: int = 100
    seed: int = 0
    controlled_vehicles: int = 1
    traffic_agent: str | None = None
    agent_options: dict[str, Any] = field(default_factory=dict)
    traffic_options: dict[str, Any] = field(default_factory=dict)
    scenario_options: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Check names and options by making the scenario and agents once (before any episode)."""
        if not isinstance(self.episodes, int) or self.episodes < 1:
            raise MabenchError(f"episodes must be a positive integer, got {self.episodes!r}")
        _Worker(self)


class _Worker:
    """One process's scenario and agents, built once and reused for every episode."""

    def __init__(self, spec: RunSpec):
        import mabench

        self.spec = spec
        self.env = mabench.make(spec.scenario, controlled_vehicles=spec.controlled_vehicles, **spec.scenario_options)
        obs_space, act_space = self.env.observation_space("ego"), self.env.action_space("ego")
        self.agents = {"ego": mabench.make_agent(spec.agent, obs_space, act_space, **spec.agent_options)}
        traffic_name = spec.traffic_agent or spec.agent
        traffic_options = spec.traffic_options if spec.traffic_agent else spec.agent_options
        for agent_id in self.env.possible_agents[1:]:
            self.agents[agent_id] = mabench.make_agent(
                traffic_name, self.env.observation_space(agent_id), self.env.action_space(agent_id), **traffic_options
            )

    def episode(self, seed: int) -> dict[str, Any]:
        env, agents = self.env, self.agents
        failures0 = {a: getattr(ag, "solver_failures", 0) for a, ag in agents.items()}
        obs, infos = env.reset(seed=seed)
        for agent_id, agent in agents.items():
            agent.reset(agent_id, seed)
        times: list[float] = []
        record: dict[str, Any] = {"seed": seed, "outcome": None, "steps": 0, "return": 0.0}
        cars: dict[str, dict[str, Any]] = {}
        try:
            while env.agents:
                actions = {}
                for agent_id in env.agents:
                    t0 = time.perf_counter()
                    actions[agent_id] = agents[agent_id].act(obs[agent_id])
                    if agent_id == "ego":
                        times.append((time.perf_counter() - t0) * 1e3)
                obs, rewards, terms, truncs, infos = env.step(actions)
                for agent_id, info in infos.items():
                    if info.get("outcome"):
                        if agent_id == "ego":
                            record.update(outcome=info["outcome"], steps=info["step"], **{"return": info["return"]})
                        cars[agent_id] = {"outcome": info["outcome"], "steps": info["step"], "return": float(info["return"]),
                                          "speed": info.get("speed")}
                        if "collided_with" in info:
                            cars[agent_id]["collided_with"] = info["collided_with"]
        except MabenchError as exc:  # e.g. an agent returned a NaN action
            record.update(outcome="error", error=str(exc), steps=env.t)
        except Exception as exc:  # noqa: BLE001 -- an agent's bug must not stop the run
            record.update(outcome="error", error=f"{type(exc).__name__}: {exc}", steps=env.t)
            record["traceback"] = traceback.format_exc(limit=4)
        if record["outcome"] != "error" and record["outcome"] is None:
            record["outcome"] = "error"
            record["error"] = "episode ended without an outcome for the ego"
        record["return"] = float(env.returns.get("ego", 0.0)) if record["outcome"] == "error" else float(record["return"])
        if len(env.possible_agents) > 1:
            # every controlled car, the ego included (mabench.evaluation.marl); cars still
            # driving when an episode failed are marked "error"
            record["agents"] = {a: cars.get(a) or {"outcome": "error", "steps": env.t, "return": float(env.returns.get(a, 0.0)),
                                                   "speed": None} for a in env.possible_agents}
        failures = {a: getattr(ag, "solver_failures", 0) - failures0[a] for a, ag in agents.items()}
        if hasattr(agents["ego"], "solver_failures"):
            record["solver_failures"] = int(failures["ego"])
        record["_times"] = times
        return record


_WORKER: _Worker | None = None


def _init_worker(spec: RunSpec) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the main process's (it keeps finished episodes)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover
        pass
    _WORKER = _Worker(spec)


def _run_one(seed: int) -> dict[str, Any]:
    return _WORKER.episode(seed)


def run_episodes(spec: RunSpec, workers: int = 1, progress: bool = True, on_record=None) -> tuple[list[dict], bool]:
    """Run ``spec.episodes`` episodes; returns (records sorted by seed, interrupted).

    ``on_record(record)`` is called as each episode finishes (e.g. to stream to a file).
    Ctrl-C stops the run and returns what finished.
    """
    from tqdm import tqdm

    seeds = [spec.seed + i for i in range(spec.episodes)]
    records: list[dict] = []
    interrupted = False
    bar = tqdm(total=len(seeds), desc=f"{spec.agent} on {spec.scenario}", unit="ep", disable=not progress, file=sys.stderr)

    def collect(record):
        records.append(record)
        if on_record is not None:
            on_record(record)
        counts = {o: sum(r["outcome"] == o for r in records) for o in ("success", "collision")}
        bar.set_postfix(success=counts["success"], collision=counts["collision"], refresh=False)
        bar.update(1)

    try:
        if workers <= 1:
            _init_worker(spec)
            for seed in seeds:
                collect(_run_one(seed))
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
            with ctx.Pool(workers, initializer=_init_worker, initargs=(spec,)) as pool:
                try:
                    for record in pool.imap_unordered(_run_one, seeds, chunksize=1):
                        collect(record)
                except KeyboardInterrupt:
                    pool.terminate()
                    raise
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    records.sort(key=lambda r: r["seed"])
    return records, interrupted


def summarise(spec: RunSpec, records: list[dict], interrupted: bool = False, wall_time: float | None = None, workers: int = 1) -> dict[str, Any]:
    """The result JSON of a run (see README, "Result files")."""
    n = len(records)
    counts = {o: sum(r["outcome"] == o for r in records) for o in RESULT_OUTCOMES}
    rates = {}
    for o in RESULT_OUTCOMES:
        lo, hi = wilson(counts[o], n)
        rates[o] = {"rate": counts[o] / n if n else None, "ci95": [lo, hi]}
    times = [t for r in records for t in r.get("_times", [])]
    successes = [r["steps"] for r in records if r["outcome"] == "success"]
    result = {
        "schema": RUN_SCHEMA,
        "agent": spec.agent,
        "scenario": spec.scenario,
        "episodes": n,
        "episodes_requested": spec.episodes,
        "seed": spec.seed,
        "controlled_vehicles": spec.controlled_vehicles,
        "traffic_agent": (spec.traffic_agent or spec.agent) if spec.controlled_vehicles > 1 else None,
        "agent_options": spec.agent_options,
        "checkpoint": describe(spec.agent, spec.agent_options),
        "scenario_options": spec.scenario_options,
        "interrupted": interrupted,
        "counts": counts,
        "rates": rates,
        "mean_return": float(np.mean([r["return"] for r in records])) if n else None,
        "mean_steps_to_success": float(np.mean(successes)) if successes else None,
        "step_time_ms": timing_summary(times),
        "solver_failures": sum(r.get("solver_failures", 0) for r in records) if any("solver_failures" in r for r in records) else None,
        "workers": workers,
        "wall_time_s": wall_time,
        "versions": versions(),
        "git_commit": git_commit(),
        "platform": {"python": platform.python_version(), "machine": platform.machine(), "system": platform.system(), "cpus": os.cpu_count()},
        "joint": joint_stats(records, RESULT_OUTCOMES) if spec.controlled_vehicles > 1 else None,
        "records": [{k: v for k, v in r.items() if not k.startswith("_")} for r in records],
    }
    return result


def versions() -> dict[str, str | None]:
    out = {}
    for package in PACKAGES:
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = None
    return out


def check_writable(path: str) -> None:
    """Fail early (before any episode) if ``path`` cannot be written."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    if os.path.isdir(path):
        raise MabenchError(f"--out {path!r} is a directory; expected a file path")
    if not os.path.isdir(directory):
        raise MabenchError(f"--out {path!r}: directory {directory!r} does not exist")
    try:
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".mabench-check-"):
            pass
    except OSError as exc:
        raise MabenchError(f"--out {path!r} is not writable: {exc.strerror}") from None


def write_json_atomic(path: str, data: Any) -> None:
    """Write JSON to a temporary file in the same directory, then rename it into place."""
    directory = os.path.dirname(os.path.abspath(path)) or "."
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1, sort_keys=False)
            fh.write("\n")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; a result file is an ordinary file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def format_table(result: dict[str, Any]) -> str:
    """A short human-readable summary of a run."""
    n = result["episodes"]
    lines = [f"{result['agent']} on {result['scenario']}: {n} episodes (seeds {result['seed']}..{result['seed'] + max(n, 1) - 1})"]
    lines.append(f"  {'outcome':<10} {'count':>6} {'rate':>7}   95% CI (Wilson)")
    for o in RESULT_OUTCOMES:
        c = result["counts"][o]
        if o == "error" and c == 0:
            continue
        r = result["rates"][o]
        rate = f"{100 * r['rate']:6.1f}%" if r["rate"] is not None else "   n/a"
        lines.append(f"  {o:<10} {c:>6} {rate}   [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}]")
    if result["counts"].get("wrong_exit") and n:
        k = result["counts"]["success"] + result["counts"]["wrong_exit"]
        lo, hi = wilson(k, n)
        lines.append(f"  any exit   {k:>6} {100 * k / n:6.1f}%   [{100 * lo:.1f}, {100 * hi:.1f}]  (the paper's success: success + wrong_exit)")
    if result.get("joint"):
        lines[0] += " -- the ego's outcomes; per car and joint below"
        lines += format_joint(result["joint"])
    st = result["step_time_ms"]
    if st["n"]:
        lines.append(f"  act time   median {st['median']:.2f} ms, p95 {st['p95']:.2f} ms, mean {st['mean']:.2f} ms")
    if result.get("mean_return") is not None:
        lines.append(f"  mean return {result['mean_return']:.2f}")
    if result.get("solver_failures") is not None:
        lines.append(f"  solver failures {result['solver_failures']}")
    return "\n".join(lines)


def git_commit() -> str | None:
    """The commit of the mabench checkout, if it is one."""
    import subprocess

    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                             cwd=os.path.dirname(os.path.abspath(__file__)))
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None
