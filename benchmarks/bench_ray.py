"""Leaderboard throughput with the Ray backend for 1 and 2 workers, and the local backend (issue 6).

    python benchmarks/bench_ray.py [--suite paper] [--episodes 120] [--workers 1 2]

Runs the first ``--episodes`` tasks of a suite (seed-major, so every agent and cell is in the
mix, as in a real run) with ``backend="ray"`` on a local Ray instance started with
``num_cpus=W`` for each W, and with the local process pool for the same W. Ray's start-up is
timed separately and not counted in episodes/s (a cluster is started once per run, not per
episode). Prints episodes/s per backend and worker count, the 2-vs-1 speed-up, and checks
that every configuration produced the same outcomes.
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mabench.evaluation import leaderboard as lb  # noqa: E402
from mabench.evaluation.suites import get_suite  # noqa: E402


def run(tasks, backend: str, workers: int, group: int = 1) -> tuple[float, float, dict]:
    records = []
    startup = 0.0
    if backend == "ray":
        import ray

        t0 = time.perf_counter()
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        startup = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        lb.execute(tasks, workers, backend, None, records.append, progress=False, group=group)  # as run_suite
        wall = time.perf_counter() - t0
    finally:
        if backend == "ray":
            ray.shutdown()
    outcomes = {(r["agent"], r["scenario"], r["seed"]): r["outcome"] for r in records}
    return wall, startup, outcomes


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", default="paper")
    parser.add_argument("--episodes", type=int, default=120, help="first N tasks of the suite")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--backends", nargs="+", default=["ray", "local"])
    args = parser.parse_args(argv)
    suite = get_suite(args.suite)
    ids = lb._checkpoint_ids(suite)
    tasks = [(a, c, s, ids[a.label]) for a, c, s in suite.tasks()[: args.episodes]]
    print(
        f"{len(tasks)} episodes: the first tasks of the {suite.name!r} suite "
        f"({len({t[1] for t in tasks})} cells x {len({t[0].label for t in tasks})} agents, seed-major)"
    )
    results, reference = {}, None
    for backend in args.backends:
        for w in args.workers:
            wall, startup, outcomes = run(tasks, backend, w, group=len(suite.agents))
            results[(backend, w)] = len(tasks) / wall
            same = reference is None or outcomes == reference
            reference = reference or outcomes
            extra = f"  (ray start-up {startup:.1f} s, not counted)" if backend == "ray" else ""
            print(
                f"{backend:5s} workers {w}: {wall:7.1f} s  {len(tasks) / wall:6.2f} episodes/s  "
                f"outcomes {'identical' if same else 'DIFFER'}{extra}",
                flush=True,
            )
    for backend in args.backends:
        if (backend, 1) in results and (backend, 2) in results:
            print(f"{backend}: 2 workers / 1 worker = {results[(backend, 2)] / results[(backend, 1)]:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
