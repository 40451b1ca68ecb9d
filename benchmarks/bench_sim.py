"""Simulation speed: stock highway-env vs mabench's scenarios, reference and fast modes (issue 4).

    python benchmarks/bench_sim.py                 # every scenario-density, seeds 0-4
    python benchmarks/bench_sim.py --ids intersection-hard merge-hard --seeds 10

Per scenario-density, in one run and with the same seeds, it steps

- ``stock``: highway-env's own env, ``gymnasium.make("intersection-v0", config=...)`` at
  30 Hz physics / 10 Hz control, the density's ``initial_vehicle_count`` /
  ``spawn_probability``, ``duration`` 13 s, ``ContinuousAction`` (acceleration + steering, so
  no meta-action controller), fixed zero action. For merge ids: ``merge-v0`` with the same
  frequencies and action, which crashes with continuous actions (its reward evaluates
  ``action in [0, 2]``; the only change here is to pass ``None`` there), has no time limit
  (capped at 200 steps here) and its own traffic (3 highway vehicles + 1 ramp vehicle,
  whatever the density), so that ratio compares different traffic;
- ``reference``: ``mabench.make(id, fast=False)``, unmodified highway-env classes;
- ``fast``: ``mabench.make(id)`` (``fast=True``), fixed action ``[0, 0]``;

and prints control steps per second of each (best of ``--repeat`` timed passes over the seeds,
wall clock, passes taken round-robin over the modes), the ratios and the peak memory, then a
markdown table for the README. Each (scenario, mode) runs in its own fresh subprocess, so
peak memory is that process's ``ru_maxrss``; ``+sim`` is its growth over the same process
right after the imports.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import warnings

import gymnasium
import highway_env  # noqa: F401  (registers the highway-env ids)
import numpy as np
from highway_env.envs.merge_env import MergeEnv

import mabench
from mabench import registry

MERGE_STEP_CAP = 200  #: [control steps] mabench's merge episode limit; merge-v0 has none
STOCK_MERGE_ID = "bench/merge-v0-continuous"


class _ContinuousMergeEnv(MergeEnv):
    """``merge-v0`` whose reward does not crash on a continuous action."""

    def _rewards(self, action):
        return super()._rewards(None)  # `action in [0, 2]` fails for an array action


def _stock_env(scenario_id: str):
    spec = registry.scenario_spec(scenario_id)
    density = spec.load().densities[spec.density]
    config = {
        "simulation_frequency": 30,
        "policy_frequency": 10,
        "duration": 13,
        "action": {"type": "ContinuousAction", "longitudinal": True, "lateral": True},
    }
    if scenario_id.startswith("intersection"):
        config.update(
            initial_vehicle_count=density["initial_vehicle_count"], spawn_probability=density["spawn_probability"]
        )
        return gymnasium.make("intersection-v0", config=config), 10**9
    if STOCK_MERGE_ID not in gymnasium.registry:
        gymnasium.register(STOCK_MERGE_ID, entry_point=_ContinuousMergeEnv)
    return gymnasium.make(STOCK_MERGE_ID, config=config), MERGE_STEP_CAP


def _run_stock(env, cap: int, seeds: list[int]) -> int:
    steps = 0
    action = np.zeros(2)
    for seed in seeds:
        env.reset(seed=seed)
        for _ in range(cap):
            _, _, terminated, truncated, _ = env.step(action)
            steps += 1
            if terminated or truncated:
                break
    return steps


def _run_mabench(env, seeds: list[int]) -> int:
    steps = 0
    for seed in seeds:
        env.reset(seed=seed)
        while env.agents:
            env.step({a: np.array([0.0, 0.0]) for a in env.agents})
            steps += 1
    return steps


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux: KiB


def worker(scenario_id: str, mode: str, seeds: list[int]) -> None:
    """Serve timed passes of one mode: each input line runs one pass over the seeds and
    answers ``{"steps", "seconds", "rss_mb", "rss_sim_mb"}`` as a JSON line."""
    base = _maxrss_mb()
    if mode == "stock":
        env, cap = _stock_env(scenario_id)
        run = lambda: _run_stock(env, cap, seeds)  # noqa: E731
    else:
        env = mabench.make(scenario_id, fast=mode == "fast")
        run = lambda: _run_mabench(env, seeds)  # noqa: E731
    run()  # warm-up
    for _ in sys.stdin:
        t0 = time.perf_counter()
        steps = run()
        seconds = time.perf_counter() - t0
        rss = _maxrss_mb()
        print(json.dumps({"steps": steps, "seconds": seconds, "rss_mb": rss, "rss_sim_mb": rss - base}), flush=True)


MODES = ("stock", "reference", "fast")


def measure(scenario_id: str, seeds: list[int], repeat: int) -> dict[str, dict[str, float]]:
    """``{mode: {"steps", "seconds", "steps_per_s", "rss_mb", "rss_sim_mb"}}``.

    One fresh subprocess per mode; the timed passes go round-robin over the modes, so a
    change of machine load hits all of them alike; the best pass of each mode is kept.
    """
    procs = {
        mode: subprocess.Popen(
            [sys.executable, __file__, "--worker", scenario_id, mode, "--seeds", str(len(seeds))],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        for mode in MODES
    }
    out: dict[str, dict[str, float]] = {}
    try:
        for _ in range(repeat):
            for mode, proc in procs.items():
                proc.stdin.write("run\n")
                proc.stdin.flush()
                res = json.loads(proc.stdout.readline())
                if mode not in out or res["seconds"] < out[mode]["seconds"]:
                    out[mode] = res
    finally:
        for proc in procs.values():
            proc.stdin.close()
            proc.wait()
    for res in out.values():
        res["steps_per_s"] = res["steps"] / res["seconds"]
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ids", nargs="*", default=None, help="scenario ids (default: all registered)")
    parser.add_argument("--seeds", type=int, default=5, help="episodes per mode: seeds 0..N-1")
    parser.add_argument("--repeat", type=int, default=3, help="timed passes per mode (best is kept)")
    parser.add_argument("--worker", nargs=2, metavar=("ID", "MODE"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    warnings.filterwarnings("ignore")
    if args.worker:
        worker(*args.worker, list(range(args.seeds)))
        return
    ids = args.ids or list(mabench.list_scenarios())
    seeds = list(range(args.seeds))
    results = {}
    header = (
        f"{'scenario':24s} {'mode':10s} {'steps':>6s} {'steps/s':>9s} {'ms/step':>8s} {'x stock':>8s} "
        f"{'peak RSS MB':>12s} {'+sim MB':>8s}"
    )
    print(header)
    print("-" * len(header))
    for sid in ids:
        r = results[sid] = measure(sid, seeds, args.repeat)
        for mode, m in r.items():
            ratio = m["steps_per_s"] / r["stock"]["steps_per_s"]
            print(
                f"{sid:24s} {mode:10s} {m['steps']:6d} {m['steps_per_s']:9.1f} {1000 / m['steps_per_s']:8.2f} "
                f"{ratio:8.2f} {m['rss_mb']:12.1f} {m['rss_sim_mb']:8.1f}"
            )
        print(f"{'':24s} fast / reference: {r['fast']['steps_per_s'] / r['reference']['steps_per_s']:.2f}x", flush=True)
    print()
    print(
        "merge-* stock = highway-env merge-v0 (3 highway vehicles + 1 ramp vehicle, ego on the highway): different traffic"
    )
    print()
    print(
        f"Command: `python benchmarks/bench_sim.py --seeds {args.seeds} --repeat {args.repeat}`"
        + (f" `--ids {' '.join(ids)}`" if args.ids else "")
    )
    print()
    print(
        "| scenario | stock highway-env [steps/s] | mabench reference [steps/s] | mabench fast [steps/s] "
        "| fast / stock | fast / reference | peak RSS stock / fast [MB] |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|")
    for sid, r in results.items():
        s, ref, f = (r[m]["steps_per_s"] for m in ("stock", "reference", "fast"))
        note = " (merge-v0 traffic)" if sid.startswith("merge") else ""
        print(
            f"| {sid} | {s:.0f}{note} | {ref:.0f} | {f:.0f} | {f / s:.1f}x | {f / ref:.1f}x "
            f"| {r['stock']['rss_mb']:.0f} / {r['fast']['rss_mb']:.0f} |"
        )


if __name__ == "__main__":
    main()
