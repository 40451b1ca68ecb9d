"""What would knowing the other cars' routes buy the plus rule? A privileged bound (docs/mpc_plus.md).

``mpc_plus`` (with any ``--agent-option``) drives dev seeds twice: as it is, and with its
neighbour prediction replaced by each car's own highway-env route at its current speed
(``predict_trajectory_constant_speed``, the prediction highway-env's priority rule uses; a car's
turn is then known before it begins). Neighbours are matched to the road's vehicles by position.
Everything else (the profiles, the conflict test, the decision) is the rule's own. The agent then
knows what no observation carries, so its counts bound what a better guess of the cars'
intentions could buy; speed changes (braking, yielding) stay unknown to both.

    python benchmarks/known_intentions.py --seed 5000 --episodes 300
    python benchmarks/known_intentions.py --agent-option patience=3

prints one JSON line per episode whose outcome differs and the counts (use seeds below 10,000).
"""

from __future__ import annotations

import collections
import contextlib
import json

import numpy as np
from _dev import dev_parser, outcome

import mabench
from mabench.agents.mpc import plus
from mabench.options import parse_key_values
from mabench.scenarios.fast import predict_constant_speed


@contextlib.contextmanager
def known_routes(env):
    """While inside, ``plus._predict`` returns each observed neighbour's route prediction."""
    own = plus._predict

    def along_routes(nb, yaw_rate, accel, m, dt, max_turn):
        out = own(nb, yaw_rate, accel, m, dt, max_turn)
        ego = env.vehicles["ego"]
        cars = [v for v in ego.road.vehicles if v is not ego]
        if not cars:
            return out
        positions = np.array([v.position for v in cars])
        times = np.arange(m) * dt
        for i in range(nb.shape[0]):
            if nb[i, 0] <= 0.5:
                continue
            d = np.hypot(*(positions - nb[i, 1:3]).T)
            j = int(np.argmin(d))
            if d[j] > 0.5 or cars[j].crashed:
                continue
            pos, heading = predict_constant_speed(cars[j], times)
            out[i, :, :2] = np.asarray(pos, dtype=float)
            out[i, :, 2] = np.asarray(heading, dtype=float)
        return out

    plus._predict = along_routes
    try:
        yield
    finally:
        plus._predict = own


def main(argv=None) -> None:
    p = dev_parser(__doc__, episodes=300)
    p.add_argument("--agent-option", action="append", metavar="KEY=VALUE", help="mpc_plus option (repeatable)")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    options = parse_key_values(args.agent_option, "--agent-option")
    agent = mabench.make_agent("mpc_plus", env.observation_space("ego"), env.action_space("ego"), **options)
    counts = {"observed": collections.Counter(), "known routes": collections.Counter()}
    for seed in range(args.seed, args.seed + args.episodes):
        seen = outcome(env, agent, seed)
        with known_routes(env):
            known = outcome(env, agent, seed)
        counts["observed"][seen] += 1
        counts["known routes"][known] += 1
        if seen != known:
            print(json.dumps({"seed": seed, "observed": seen, "known_routes": known}), flush=True)
    last = args.seed + args.episodes - 1
    print(f"# mpc_plus {options}, {args.scenario} seeds {args.seed}-{last}: success / collision / timeout")
    for name, c in counts.items():
        print(f"#   {name:12s} {c['success']} / {c['collision']} / {c['timeout']}  {dict(c)}")


if __name__ == "__main__":
    main()
