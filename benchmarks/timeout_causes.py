"""Why do intersection episodes time out? Wrecks of traffic-only crashes on the ego's route (docs/mpc_plus.md).

highway-env's traffic does not avoid every crash: two IDM cars on crossing lanes can collide in
the junction, and a crashed car stays where it stopped, as a wreck, for the rest of the episode
(mabench keeps highway-env's traffic as it is). A wreck on the ego's remaining route blocks it
for good: no gap acceptance can pass it, only driving around it could.

For each seed, the agent drives one episode; every traffic car that crashes is recorded with the
time of its crash (a crash in the ego's last step is not: that is the ego's own collision).
An episode counts as *blocked* when, at its end, a wreck stands within
``--near`` metres (centre to the nearest remaining route point) of the route the ego still had
to drive.

    python benchmarks/timeout_causes.py --scenario intersection-hard --seed 5000 --episodes 100

prints one JSON line per episode and a summary (use seeds below 10,000, outside the leaderboards').
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np

import mabench

DT = 0.1  #: [s] control step


def episode(env, agent, seed: int, near: float) -> dict:
    """Outcome, end time, traffic crashes and route-blocking wrecks of one episode."""
    obs, _ = env.reset(seed=seed)
    agent.reset("ego", seed)
    crashed_at: dict[int, tuple[float, object]] = {}
    t = 0
    while True:
        route = np.asarray(obs["ego"]["route"], dtype=float)[:, :2]
        obs, _, term, trunc, info = env.step({"ego": agent.act(obs["ego"])})
        t += 1
        if term["ego"] or trunc["ego"]:
            break  # (a car crashing in the ego's last step is the ego's own collision partner)
        controlled = set(map(id, env.vehicles.values()))
        for v in env.world.road.vehicles:
            if v.crashed and id(v) not in controlled and id(v) not in crashed_at:
                crashed_at[id(v)] = (t * DT, v)
    blocking = [
        tc for tc, v in crashed_at.values() if float(np.min(np.hypot(*(route - v.position[None, :2]).T))) < near
    ]
    return {
        "seed": seed,
        "outcome": info["ego"]["outcome"],
        "t": round(t * DT, 1),
        "traffic_wrecks": len(crashed_at),
        "blocked_since": round(min(blocking), 1) if blocking else None,
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="intersection-hard")
    p.add_argument("--seed", type=int, default=5000)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--agent", default="mpc_plus")
    p.add_argument("--near", type=float, default=3.0, help="[m] a wreck this close to the remaining route blocks it")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    agent = mabench.make_agent(args.agent, env.observation_space("ego"), env.action_space("ego"))
    table, wrecked = collections.Counter(), collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        row = episode(env, agent, seed, args.near)
        table[(row["outcome"], row["blocked_since"] is not None)] += 1
        wrecked[row["outcome"]] += row["traffic_wrecks"] > 0
        print(json.dumps(row), flush=True)
    print(f"# {args.agent} on {args.scenario}, seeds {args.seed}-{args.seed + args.episodes - 1}")
    for outcome in sorted({o for o, _ in table}):
        n = table[(outcome, False)] + table[(outcome, True)]
        print(
            f"#   {outcome}: {n}; with a traffic crash: {wrecked[outcome]}; "
            f"route blocked by a wreck at the end: {table[(outcome, True)]}"
        )


if __name__ == "__main__":
    main()
