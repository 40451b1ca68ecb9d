"""How many uncontrolled cars each scenario places at reset (episode records' ``traffic_at_start``).

The intersection's ``initial_vehicle_count`` n is highway-env's: ``IntersectionEnv._make_vehicles``
makes n - 1 placement attempts, each kept with probability 0.6 (whatever the density's
``spawn_probability``, which governs the later spawns) and only 15 m clear of the cars already
placed, plus one car that always goes straight. So fewer than n cars stand at reset; more spawn
during the episode. The merge places its highway cars itself (``MIN_GAP`` apart; with K > 1 the
controlled cars take places first).

    python benchmarks/traffic_counts.py --seed 0 --episodes 200
    python benchmarks/traffic_counts.py --controlled-vehicles 3 --seed 20000 --episodes 500
"""

from __future__ import annotations

import collections

from _dev import dev_parser

import mabench

SCENARIOS = [
    "intersection-easy",
    "intersection-moderate",
    "intersection-hard",
    "intersection-extreme",
    "merge-easy",
    "merge-moderate",
    "merge-hard",
    "merge-paper",
]


def main() -> None:
    p = dev_parser(__doc__, episodes=200)
    p.set_defaults(seed=0, scenario=None)
    p.add_argument("--controlled-vehicles", type=int, default=1)
    args = p.parse_args()
    for name in [args.scenario] if args.scenario else SCENARIOS:
        env = mabench.make(name, controlled_vehicles=args.controlled_vehicles)
        counts = []
        for seed in range(args.seed, args.seed + args.episodes):
            env.reset(seed=seed)
            counts.append(len(env.world.road.vehicles) - len(env.vehicles))
        histogram = dict(sorted(collections.Counter(counts).items()))
        print(
            f"{name}@{args.controlled_vehicles}: mean {sum(counts) / len(counts):.2f} cars at reset "
            f"(seeds {args.seed}..{args.seed + args.episodes - 1}; count: episodes {histogram})"
        )


if __name__ == "__main__":
    main()
