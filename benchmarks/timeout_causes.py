"""Why do intersection episodes time out? Wrecks of traffic-only crashes on the ego's route (docs/mpc_plus.md).

highway-env's traffic does not avoid every crash: two IDM cars on crossing lanes can collide in
the junction, and a crashed car stays where it stopped, as a wreck, for the rest of the episode
(mabench keeps highway-env's traffic as it is). A wreck on the ego's remaining route blocks it
for good: no gap acceptance can pass it, only driving around it could.

For each seed, the agent drives one episode; every traffic car that crashes is recorded with the
time of its crash (a crash in the ego's last step is not: that is the ego's own collision).
Each row also says how far short of the goal the episode ended (``short_m``) and how long the
ego stood (``stood_s``, slower than 0.5 m/s) and for how much of that a traffic car was yielding
to the ego (``stood_yielded_s``: by highway-env's own test, ``RegulatedRoad.is_conflict_possible``
and ``respect_priorities``, on an intersection); the summary bins the timeouts that were not
blocked by that distance (under 10 m is under a second at the intersection's 10 m/s).
``leader_gap_m`` and ``leader_speed`` describe the nearest car ahead on the ego's route at the
end (within 15 m along it, heading its way), the car it was following; the summary counts the
timeouts not blocked that end behind one slower than 0.9 x the ego's speed limit (``limit``).
An episode counts as *blocked* when, at its end, a wreck stands within
``--near`` metres (centre to the nearest remaining route point) of the route the ego still had
to drive.

    python benchmarks/timeout_causes.py --scenario intersection-hard --seed 5000 --episodes 100
    python benchmarks/timeout_causes.py --agent-option patience=3   # an option of the agent

prints one JSON line per episode and a summary (use seeds below 10,000, outside the leaderboards').
"""

from __future__ import annotations

import collections
import json

import numpy as np
from _dev import dev_parser
from highway_env.road.regulation import RegulatedRoad

import mabench
from mabench.options import parse_key_values

DT = 0.1  #: [s] control step
STANDING = 0.5  #: [m/s] slower counts as standing (``stood_s``)
LEADER_REACH = 15.0  #: [m] along the route: a car this close ahead sets the ego's pace
LEADER_SLOW = 0.9  #: a leader slower than this share of the ego's speed limit held the ego back


def episode(env, agent, seed: int, near: float) -> dict:
    """Outcome, end time, distance short of the goal [m], time standing [s], traffic crashes
    and route-blocking wrecks of one episode."""
    obs, _ = env.reset(seed=seed)
    agent.reset("ego", seed)
    crashed_at: dict[int, tuple[float, object]] = {}
    t = stood = yielded = 0
    while True:
        full_route = np.asarray(obs["ego"]["route"], dtype=float)
        route = full_route[:, :2]
        standing = float(obs["ego"]["state"][3]) < STANDING
        stood += standing
        if standing and isinstance(env.world.road, RegulatedRoad):
            yielded += yields_to(env.world.road, env.vehicles["ego"])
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
    goal = env.routes["ego"].goal_s
    leader = leader_ahead(env, full_route)
    return {
        "seed": seed,
        "outcome": info["ego"]["outcome"],
        "t": round(t * DT, 1),
        "limit": float(full_route[0, 3]),
        "short_m": round(goal * (1.0 - info["ego"]["progress"]), 1),
        "stood_s": round(stood * DT, 1),
        "stood_yielded_s": round(yielded * DT, 1),
        "traffic_wrecks": len(crashed_at),
        "blocked_since": round(min(blocking), 1) if blocking else None,
        "leader_gap_m": None if leader is None else round(leader[0], 1),
        "leader_speed": None if leader is None else round(leader[1], 1),
    }


def leader_ahead(env, route: np.ndarray, reach: float = LEADER_REACH) -> tuple[float, float] | None:
    """(centre distance [m], speed [m/s]) of the nearest traffic car ahead on the ego's route at the
    episode's end: within ``reach`` metres along it, 2 m of a route point and 30 degrees of the
    route's heading there (a car the ego follows), or None."""
    ego = env.vehicles["ego"]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route[:, :2], axis=0).T))])
    ahead = s <= reach
    best = None
    for v in env.world.road.vehicles:
        if v is ego:
            continue
        d = np.hypot(*(route[ahead, :2] - v.position[None, :2]).T)
        i = int(np.argmin(d))
        turn = abs((v.heading - route[ahead][i, 2] + np.pi) % (2 * np.pi) - np.pi)
        if d[i] < 2.0 and turn < np.radians(30):
            gap = float(np.hypot(*(v.position - ego.position)))
            if best is None or gap < best[0]:
                best = (gap, float(v.speed))
    return best


def yields_to(road, ego) -> bool:
    """Some traffic car is yielding now and would yield to ``ego`` (highway-env's own rule)."""
    return any(
        getattr(v, "is_yielding", False)
        and RegulatedRoad.is_conflict_possible(v, ego)
        and RegulatedRoad.respect_priorities(v, ego) is v
        for v in road.vehicles
        if v is not ego
    )


SHORT_EDGES = (10.0, 25.0, 50.0)  #: [m] at 10 m/s: 1 s, 2.5 s, 5 s of driving
SHORT_BINS = ("< 10 m", "10-25 m", "25-50 m", ">= 50 m")


def main(argv=None) -> None:
    p = dev_parser(__doc__)
    p.add_argument("--agent", default="mpc_plus")
    p.add_argument("--agent-option", action="append", metavar="KEY=VALUE", help="agent option (repeatable)")
    p.add_argument("--near", type=float, default=3.0, help="[m] a wreck this close to the remaining route blocks it")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    options = parse_key_values(args.agent_option, "--agent-option")
    agent = mabench.make_agent(args.agent, env.observation_space("ego"), env.action_space("ego"), **options)
    table, wrecked = collections.Counter(), collections.Counter()
    short = collections.Counter()
    stood = collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        row = episode(env, agent, seed, args.near)
        table[(row["outcome"], row["blocked_since"] is not None)] += 1
        wrecked[row["outcome"]] += row["traffic_wrecks"] > 0
        stood[row["outcome"]] += row["stood_s"]
        stood[row["outcome"] + " yielded"] += row["stood_yielded_s"]
        if row["outcome"] == "timeout" and row["blocked_since"] is None:
            short[SHORT_BINS[np.searchsorted(SHORT_EDGES, row["short_m"])]] += 1
            slow = row["leader_speed"] is not None and row["leader_speed"] < LEADER_SLOW * row["limit"]
            short["behind a slow leader"] += slow
        print(json.dumps(row), flush=True)
    print(
        f"# {args.agent}{' ' + str(options) if options else ''} on {args.scenario}, seeds {args.seed}-{args.seed + args.episodes - 1}"
    )
    for outcome in sorted({o for o, _ in table}):
        n = table[(outcome, False)] + table[(outcome, True)]
        print(
            f"#   {outcome}: {n}; with a traffic crash: {wrecked[outcome]}; "
            f"route blocked by a wreck at the end: {table[(outcome, True)]}; "
            f"stood {stood[outcome]:.1f} s, a car yielding to the ego in {stood[outcome + ' yielded']:.1f} s of it"
        )
    if short:
        print(
            "#   timeouts not blocked, by distance short of the goal: "
            + ", ".join(f"{b}: {short[b]}" for b in SHORT_BINS)
        )
        print(
            f"#   timeouts not blocked that end behind a car ahead on the route (within {LEADER_REACH:g} m) slower "
            f"than {LEADER_SLOW:g} x the speed limit: {short['behind a slow leader']}"
        )


if __name__ == "__main__":
    main()
