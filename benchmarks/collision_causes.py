"""How the ego's collisions happen: one line per collision of an agent on dev seeds (docs/mpc_plus.md).

For each episode that ends in a collision of the ego, the other crashed car nearest to it is
reported in the ego's frame at the end (``fwd`` ahead, ``left`` to its left [m], ``dh`` its
heading relative to the ego's [deg]), with both speeds and the other's highway-env lane, and a
kind:

- ``side``: the other car's centre is beside the ego's (|fwd| < 2.5 m, half a car length), e.g. a
  car turning into the exit lane the ego is entering;
- ``front, ego slow``: ahead of the ego (fwd >= 2.5 m) while the ego is at 3 m/s or less (braking
  to a stop, or standing, near the junction);
- ``front``: ahead, the ego faster;
- ``rear``: behind the ego (fwd <= -2.5 m).

    python benchmarks/collision_causes.py --scenario intersection-hard --seed 5000 --episodes 300 \\
        --agent-option defer_decel=4 --agent-option patience=2
"""

from __future__ import annotations

import collections
import json

import numpy as np
from _dev import dev_parser, outcome

import mabench
from mabench.options import parse_key_values


def kind(fwd: float, ego_speed: float) -> str:
    if fwd >= 2.5:
        return "front, ego slow" if ego_speed <= 3.0 else "front"
    return "rear" if fwd <= -2.5 else "side"


def collision(env, agent, seed: int) -> dict | None:
    """The collision of episode ``seed`` (None if it ends otherwise)."""
    if outcome(env, agent, seed) != "collision":
        return None
    ego = env.vehicles["ego"]
    crashed = [v for v in ego.road.vehicles if v is not ego and v.crashed]
    row = {"seed": seed, "t": round(env.t / env.config.policy_frequency, 1), "ego_speed": round(float(ego.speed), 1)}
    if not crashed:
        return {**row, "kind": "unknown"}
    other = min(crashed, key=lambda v: float(np.hypot(*(v.position - ego.position))))
    dx, dy = other.position - ego.position
    c, s = np.cos(ego.heading), np.sin(ego.heading)
    fwd, left = float(dx * c + dy * s), float(-dx * s + dy * c)
    dh = float(np.degrees(np.arctan2(np.sin(other.heading - ego.heading), np.cos(other.heading - ego.heading))))
    return {
        **row,
        "fwd": round(fwd, 1),
        "left": round(left, 1),
        "dh": round(dh),
        "other_speed": round(float(other.speed), 1),
        "other_lane": list(other.lane_index[:2]) if other.lane_index else None,
        "kind": kind(fwd, float(ego.speed)),
    }


def main(argv=None) -> None:
    p = dev_parser(__doc__, episodes=300)
    p.add_argument("--agent", default="mpc_plus")
    p.add_argument("--agent-option", action="append", metavar="KEY=VALUE", help="agent option (repeatable)")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    options = parse_key_values(args.agent_option, "--agent-option")
    agent = mabench.make_agent(args.agent, env.observation_space("ego"), env.action_space("ego"), **options)
    kinds = collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        row = collision(env, agent, seed)
        if row is not None:
            kinds[row["kind"]] += 1
            print(json.dumps(row), flush=True)
    n = sum(kinds.values())
    print(
        f"# {args.agent} {options}, {args.scenario} seeds {args.seed}-{args.seed + args.episodes - 1}: {n} collisions"
    )
    for k, v in kinds.most_common():
        print(f"#   {k}: {v}")


if __name__ == "__main__":
    main()
