"""IPOPT solve time with and without MUMPS's automatic scaling and permutation, on recorded solves.

Drives Pure MPC and MPC-RL through every scenario (``--seeds`` episodes each) and records every
IPOPT call the controller makes (initial guess, multipliers, parameters, bounds). It then replays
the recorded calls through two solvers built from the same NLP -- ours (``ipopt.mumps_scaling=0``,
``ipopt.mumps_permuting_scaling=0``, ``problem.ipopt_options``) and one with MUMPS's defaults --
alternating solver by solver at every call and the order every round, and prints the median and
mean solve time, the iterations, the failures and the largest difference in the solution.

    python benchmarks/bench_mumps.py [--seeds 3] [--rounds 2]
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import mabench  # noqa: E402
from mabench.agents.mpc import controller as C  # noqa: E402
from mabench.agents.mpc import problem as P  # noqa: E402

SCENARIOS = ["intersection-easy", "intersection-moderate", "intersection-hard", "merge-easy", "merge-moderate", "merge-hard"]


def record(seeds: int) -> list[dict]:
    """Every solver call made while Pure MPC and MPC-RL drive ``seeds`` episodes per scenario."""
    calls = []
    plain = C.BufferedSolver.__call__

    def spy(self, **kwargs):
        calls.append({k: np.array(v, dtype=float, copy=True) for k, v in kwargs.items() if v is not None})
        return plain(self, **kwargs)

    C.BufferedSolver.__call__ = spy
    try:
        for scenario in SCENARIOS:
            env = mabench.make(scenario)
            for name in ("mpc", "mpc_rl"):
                agent = mabench.make_agent(name, env.observation_space("ego"), env.action_space("ego"))
                for seed in range(100, 100 + seeds):
                    obs, _ = env.reset(seed=seed)
                    agent.reset("ego", seed=seed)
                    while env.agents:
                        obs, *_ = env.step({"ego": agent.act(obs["ego"])})
            env.close()
    finally:
        C.BufferedSolver.__call__ = plain
    return calls


def solver(mumps_defaults: bool) -> C.BufferedSolver:
    """A separate IPOPT solver of the default NLP; ``error_on_fail`` off, so that failures are
    counted from ``stats()`` rather than raised."""
    opts = {**P.ipopt_options(100, 1e-6, "exact", True), "error_on_fail": False}
    if mumps_defaults:
        del opts["ipopt.mumps_scaling"], opts["ipopt.mumps_permuting_scaling"]
    return C.BufferedSolver(P.make_problem(opts).solver)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="episodes per agent and scenario")
    parser.add_argument("--rounds", type=int, default=2, help="replays of all recorded calls")
    args = parser.parse_args(argv)

    calls = record(args.seeds)
    print(f"recorded {len(calls)} IPOPT calls: Pure MPC and MPC-RL, {args.seeds} episodes each in {len(SCENARIOS)} scenarios")
    solvers = {"ours (no MUMPS scaling/permutation)": solver(False), "MUMPS's defaults": solver(True)}
    names = list(solvers)
    times = {n: [] for n in names}
    iters = {n: [] for n in names}
    fails = {n: 0 for n in names}
    xs = {n: [] for n in names}
    for r in range(args.rounds):
        for call in calls:
            for n in names if r % 2 == 0 else names[::-1]:
                s = solvers[n]
                t0 = time.perf_counter()
                out = s(**call)
                times[n].append(time.perf_counter() - t0)
                if r == 0:
                    st = s.stats()
                    iters[n].append(st["iter_count"])
                    fails[n] += not st["success"]
                    xs[n].append(out["x"].copy())
    for n in names:
        t = np.array(times[n]) * 1e3
        print(f"{n:38s} median {np.median(t):.3f} ms  mean {t.mean():.3f} ms  iterations {np.mean(iters[n]):.2f}  failures {fails[n]}")
    a, b = names
    same_iters = sum(i == j for i, j in zip(iters[a], iters[b]))
    diff = max(float(np.abs(x - y).max()) for x, y in zip(xs[a], xs[b]))
    ta, tb = np.array(times[a]), np.array(times[b])
    print(f"defaults / ours: median {np.median(tb) / np.median(ta):.3f}, mean {tb.mean() / ta.mean():.3f}; "
          f"same iteration count in {same_iters} of {len(calls)} calls; largest |x difference| {diff:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
