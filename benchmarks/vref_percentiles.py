"""Which reference speeds do the learned MPC-RLs choose? (docs/decisions.md, "What the learned v_ref does")

Drives each agent on the same development seeds and prints, per agent, the outcomes, the 1st / 5th /
25th / 50th percentiles of the v_ref it chose over all control steps, and the share of steps at the
ceiling (1.5 x the route's speed limit, within 0.05 m/s).

    python benchmarks/vref_percentiles.py --scenario intersection-hard --seed 5000 --episodes 40

(use seeds below 10,000, outside the leaderboards').
"""

from __future__ import annotations

import collections

import numpy as np
from _dev import dev_parser

import mabench
from mabench.agents.learned import route_speed_limit

CEILING = 1.5  #: v_ref's maximum, as a multiple of the route's speed limit (speed_limit scaling)


def main(argv=None) -> None:
    p = dev_parser(__doc__, episodes=40)
    p.add_argument("--agents", default="mpc_rl,mpc_rl_plus")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    print(f"# {args.scenario}, seeds {args.seed}-{args.seed + args.episodes - 1}")
    for name in args.agents.split(","):
        agent = mabench.make_agent(name, env.observation_space("ego"), env.action_space("ego"))
        v_refs, at_ceiling, outcomes = [], 0, collections.Counter()
        for seed in range(args.seed, args.seed + args.episodes):
            obs, _ = env.reset(seed=seed)
            agent.reset("ego", seed)
            while True:
                action = agent.act(obs["ego"])
                v_refs.append(agent.last_v_ref)
                at_ceiling += abs(agent.last_v_ref - CEILING * route_speed_limit(obs["ego"])) < 0.05
                obs, _, term, trunc, info = env.step({"ego": action})
                if term["ego"] or trunc["ego"]:
                    outcomes[info["ego"]["outcome"]] += 1
                    break
        q = np.percentile(v_refs, [1, 5, 25, 50])
        print(
            f"{name}: {dict(sorted(outcomes.items()))}; {len(v_refs)} steps; v_ref percentiles 1/5/25/50: "
            + " / ".join(f"{x:.1f}" for x in q)
            + f" m/s; at the ceiling in {100 * at_ceiling / len(v_refs):.1f} % of the steps",
            flush=True,
        )


if __name__ == "__main__":
    main()
