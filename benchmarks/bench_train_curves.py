"""Learning curves of ``mabench train`` by the previous path and the new one, side by side.

    python benchmarks/bench_train_curves.py [--agent ppo] [--scenario intersection-easy] [--seeds 0 1] [--steps 40960]
    python benchmarks/bench_train_curves.py --compare cold_start --agent mpc_rl --scenario intersection-hard

Runs ``mabench train --rollout supersuit`` (SuperSuit's vector env + SB3's lockstep loop) and
``--rollout workers`` (the default) with ``--envs 2``, the same seeds and hyper-parameters, and
prints per update (4096 steps) the mean episode return and the success rate of each run, the
mean over seeds of each path, and the paths' difference against the seeds' (the mean absolute
difference of the per-update returns between the paths at one seed, and between two seeds of one
path). The two paths draw different random numbers (SB3 samples the action noise step by
step, the workers path a rollout's noise at its start), so the runs differ episode by episode;
what should match is the distribution of the curves.

``--compare cold_start`` (MPC-RL): the MPC always warm-started (``--mpc-option
cold_start_jump=none``, the previous solver path) against the default cold start after a jump of
v_ref (``TRAIN_MPC_OPTIONS``), both ``--rollout workers``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import subprocess
import sys
import tempfile

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mabench.training import read_progress  # noqa: E402

#: per comparison: (previous, new) path -> its extra ``mabench train`` arguments
COMPARISONS = {
    "rollout": {"supersuit": ["--rollout", "supersuit"], "workers": ["--rollout", "workers"]},
    "cold_start": {"warm": ["--mpc-option", "cold_start_jump=none"], "cold": []},
}


def run(
    agent: str, scenario: str, seed: int, steps: int, extra: list[str], envs: int, out: str
) -> dict[str, np.ndarray]:
    cmd = [
        sys.executable,
        "-m",
        "mabench",
        "train",
        "--agent",
        agent,
        "--scenario",
        scenario,
        "--steps",
        str(steps),
        "--seed",
        str(seed),
        "--envs",
        str(envs),
        *extra,
        "--out",
        out,
        "--checkpoint-every",
        str(10**9),
    ]
    subprocess.run(
        cmd,
        cwd=str(REPO),
        env={**os.environ, "SDL_VIDEODRIVER": "dummy"},
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return read_progress(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agent", default="ppo")
    ap.add_argument("--scenario", default="intersection-easy")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--steps", type=int, default=40960)
    ap.add_argument("--envs", type=int, default=2)
    ap.add_argument("--compare", default="rollout", choices=list(COMPARISONS))
    ap.add_argument("--out", default=None, help="also append the results (text) here")
    args = ap.parse_args()
    paths = COMPARISONS[args.compare]
    old, new = names = tuple(paths)  # (previous, new)
    curves: dict[tuple[str, int], dict[str, np.ndarray]] = {}
    with tempfile.TemporaryDirectory(prefix="curves_") as tmp:
        for seed in args.seeds:
            for path in names:
                curves[(path, seed)] = run(
                    args.agent,
                    args.scenario,
                    seed,
                    args.steps,
                    paths[path],
                    args.envs,
                    os.path.join(tmp, f"{path}_{seed}"),
                )
    lines = [
        f"learning curves ({args.compare}: {old} vs {new}): {args.agent} on {args.scenario}, --envs {args.envs}, "
        f"{args.steps} steps, seeds {args.seeds}; per update: mean return / success rate / rollout steps/s"
    ]
    n = min(len(c["rollout/mean_return"]) for c in curves.values())
    header = "update  " + "  ".join(f"{p[:9]:>9} s{s}" + " " * 12 for s in args.seeds for p in names)
    lines.append(header)
    for u in range(n):
        row = [f"{u + 1:6d}  "]
        for seed in args.seeds:
            for path in names:
                c = curves[(path, seed)]
                row.append(
                    f"{c['rollout/mean_return'][u]:7.1f} / {c['rollout/success_rate'][u]:.2f} / {c['time/steps_per_s'][u]:4.0f}  "
                )
        lines.append("".join(row))
    means = {p: np.mean([curves[(p, s)]["rollout/mean_return"][:n] for s in args.seeds], axis=0) for p in names}
    succ = {p: np.mean([curves[(p, s)]["rollout/success_rate"][:n] for s in args.seeds], axis=0) for p in names}
    lines.append("mean over seeds, per update (return | success):")
    for p in names:
        lines.append(
            f"  {p:<10} " + " ".join(f"{x:6.1f}" for x in means[p]) + "  |  " + " ".join(f"{x:.2f}" for x in succ[p])
        )
    # Paths against seed noise: the mean |difference| of the per-update returns between the two
    # paths at the same seed, against that between two seeds of the same path.
    ret = {key: c["rollout/mean_return"][:n] for key, c in curves.items()}
    between_paths = np.mean([np.abs(ret[(new, s)] - ret[(old, s)]).mean() for s in args.seeds])
    pairs = [(a, b) for i, a in enumerate(args.seeds) for b in args.seeds[i + 1 :]]
    between_seeds = (
        {p: np.mean([np.abs(ret[(p, a)] - ret[(p, b)]).mean() for a, b in pairs]) for p in names} if pairs else {}
    )
    late = slice(n // 2, n)
    diff = np.mean([ret[(new, s)] - ret[(old, s)] for s in args.seeds])
    lines.append(
        f"mean return, {new} - {old}: {diff:+.2f} over all updates; second half: {new} "
        f"{means[new][late].mean():.1f}, {old} {means[old][late].mean():.1f}; success in the last "
        f"update: {new} {succ[new][-1]:.2f}, {old} {succ[old][-1]:.2f}"
    )
    lines.append(
        f"mean |difference| of the per-update return: between the paths at the same seed {between_paths:.1f}; "
        + (
            "between seeds of the same path " + ", ".join(f"{p} {v:.1f}" for p, v in between_seeds.items())
            if between_seeds
            else "(one seed: no seed-to-seed reference)"
        )
    )
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(text + "\n\n")


if __name__ == "__main__":
    main()
