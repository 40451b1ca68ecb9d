"""How fast does a Pure PPO checkpoint drive, per outcome? (docs/reference.md, contract v3)

The ``features`` saturate at 22.5 m/s (v / v_max clipped at 1.5, vx and vy at 20 m/s), the speed
at which the paper's reward stops paying for speed. This counts, per outcome, the episodes whose
top speed passes 22.5 m/s and the share of their steps above it.

    python benchmarks/ppo_speeds.py --scenario intersection-easy --seed 5000 --episodes 100

(use seeds below 10,000, outside the leaderboards'; ``--checkpoint`` defaults to the shipped one).
"""

from __future__ import annotations

import argparse
import collections

import numpy as np

import mabench

SATURATION = 22.5  #: [m/s] 1.5 v_max: where ``features`` stop telling speeds apart


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="intersection-easy")
    ap.add_argument("--seed", type=int, default=5000)
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--checkpoint", default=None, help="policy .json (default: the shipped Pure PPO)")
    args = ap.parse_args()
    env = mabench.make(args.scenario)
    options = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    agent = mabench.make_agent("ppo", env.observation_space("ego"), env.action_space("ego"), **options)
    by_outcome: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)
    for seed in range(args.seed, args.seed + args.episodes):
        obs, _ = env.reset(seed=seed)
        agent.reset("ego", seed)
        speeds, info = [], {}
        while "ego" in obs:
            obs, _, term, trunc, info = env.step({"ego": agent.act(obs["ego"])})
            if "ego" in obs:
                speeds.append(float(obs["ego"]["state"][3]))
            if term.get("ego") or trunc.get("ego"):
                break
        s = np.array(speeds or [0.0])
        by_outcome[info["ego"]["outcome"]].append((float(s.max()), float((s > SATURATION).mean())))
    print(f"{args.scenario}, seeds {args.seed}-{args.seed + args.episodes - 1}, {args.checkpoint or 'shipped ppo'}")
    total = 0
    for outcome, rows in sorted(by_outcome.items()):
        top = np.array([r[0] for r in rows])
        over = int((top > SATURATION).sum())
        total += over
        print(
            f"  {outcome:10s} {len(rows):4d} episodes: top speed median {np.median(top):.1f} m/s "
            f"(min {top.min():.1f}, max {top.max():.1f}); {over} pass {SATURATION} m/s, "
            f"{np.mean([r[1] for r in rows]):.0%} of their steps above it on average"
        )
    print(f"  all        {args.episodes:4d} episodes: {total} pass {SATURATION} m/s")


if __name__ == "__main__":
    main()
