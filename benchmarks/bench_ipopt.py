"""IPOPT option choices, compared on recorded solves: ours against the alternatives.

Drives Pure MPC and MPC-RL through every scenario (``--seeds`` episodes each) and records every
IPOPT call the controller makes (initial guess, multipliers, parameters, bounds). It then replays
the recorded calls through solvers built from the same NLP (``problem.make_problem``) with
different IPOPT options, alternating solver by solver at every call and the order every round:

- ours: ``problem.ipopt_options`` (the default);
- MUMPS's defaults: with MUMPS's automatic scaling and permutation (ours switches them off);
- centred warm start: the guess and multipliers pushed 1e-3 into the interior, mu_init 1e-3,
  adaptive barrier (``problem.CENTRED_WARM_START``; ours pushes by 1e-8 and keeps mu at 1e-8);
- ours with the adaptive barrier update instead of the monotone one;
- IPOPT's step checks: residuals and iterative refinement of every KKT solve
  (``fast_step_computation`` no, IPOPT's default; ours trusts MUMPS's step).

For each it prints the median and mean solve time, the iterations (mean, p95, max, share of
calls that need none), the failures, the calls with the same iteration count as ours, and the
largest difference from our solution (x, and the first input u_0 alone).

    python benchmarks/bench_ipopt.py [--seeds 3] [--rounds 2]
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

SCENARIOS = [
    "intersection-easy",
    "intersection-moderate",
    "intersection-hard",
    "merge-easy",
    "merge-moderate",
    "merge-hard",
]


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


def variants() -> dict[str, dict]:
    """Name -> IPOPT options; ``error_on_fail`` off, so that failures are counted from
    ``stats()`` rather than raised."""
    ours = {**P.ipopt_options(100, 1e-6, "exact", True), "error_on_fail": False}
    mumps = {k: v for k, v in ours.items() if k not in ("ipopt.mumps_scaling", "ipopt.mumps_permuting_scaling")}
    return {
        "ours": ours,
        "MUMPS's defaults": mumps,
        "centred warm start (before)": {**ours, **P.CENTRED_WARM_START},
        "ours, adaptive barrier": {**ours, "ipopt.mu_strategy": "adaptive"},
        "IPOPT's step checks": {**ours, "ipopt.fast_step_computation": "no"},
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="episodes per agent and scenario")
    parser.add_argument("--rounds", type=int, default=2, help="replays of all recorded calls")
    args = parser.parse_args(argv)

    calls = record(args.seeds)
    print(
        f"recorded {len(calls)} IPOPT calls: Pure MPC and MPC-RL, {args.seeds} episodes each in {len(SCENARIOS)} scenarios"
    )
    solvers = {n: C.BufferedSolver(P.make_problem(o).solver) for n, o in variants().items()}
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
    ours = names[0]
    t_ours = np.array(times[ours])
    for n in names:
        t, it = np.array(times[n]), np.array(iters[n])
        print(
            f"{n:27s} median {np.median(t) * 1e3:.3f} ms  mean {t.mean() * 1e3:.3f} ms  iterations mean {it.mean():.2f} "
            f"p95 {np.percentile(it, 95):.0f} max {it.max()} none {np.mean(it == 0) * 100:.0f} %  failures {fails[n]}"
        )
        if n != ours:
            same = sum(i == j for i, j in zip(iters[n], iters[ours]))
            dx = max(float(np.abs(x - y).max()) for x, y in zip(xs[n], xs[ours]))
            du = max(float(np.abs(x[:2] - y[:2]).max()) for x, y in zip(xs[n], xs[ours]))
            print(
                f"  {n} / ours: median {np.median(t) / np.median(t_ours):.3f}, mean {t.mean() / t_ours.mean():.3f}; "
                f"same iteration count in {same} of {len(calls)} calls; largest |x difference| {dx:.1e}, |u_0| {du:.1e}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
