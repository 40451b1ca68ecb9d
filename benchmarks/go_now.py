"""Would driving on have worked where ``mpc_plus`` slows for a conflict? (docs/mpc_plus.md)

``mpc_plus`` drives each episode. At a step where its full-speed profile meets a conflict (the ego
within 40 m of the junction centre and not yet through it; at most one sample per ``--every``
steps), a copy of the world (``copy.deepcopy``) goes on with the ego driving on at the limit,
blind (the pure-pursuit ``lane_follow``), for ``--commit`` seconds, and then with ``--then``:
``lane_follow`` (blind to the end) or a fresh ``mpc_plus`` (the rule again). The branch's outcome
says whether taking that gap would have worked: the traffic brakes for a car already in its
lane, and a car predicted to cross may turn away.

Each sample is described by its most imminent conflict (the neighbour whose conflict with the
full-speed profile comes first): when it comes (``t_first``), how far the neighbour is from the
ego and from the junction centre, its speed and heading relative to the ego's. The summary bins
the branches' outcomes by these; a rule could drop a conflict only where driving on is safe.

    python benchmarks/go_now.py --seed 5000 --episodes 300
    python benchmarks/go_now.py --then mpc_plus --commit 1.0
    python benchmarks/go_now.py --summarise part1.txt part2.txt   # one summary of earlier runs

prints one JSON line per sample and the summary (use seeds below 10,000, outside the leaderboards').
"""

from __future__ import annotations

import collections
import copy
import json

import numpy as np
from _dev import dev_parser

import mabench
from mabench.agents.baselines import LaneFollow

DT = 0.1  #: [s] control step
NEAR_JUNCTION = 40.0  #: [m] samples only while the ego is this close to the junction centre ...
THROUGH_Y = -3.0  #: ... and has not yet reached the exit lane (y below this: through the junction)

BINS = {
    "t_first": (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.1),
    "dist": (0.0, 10.0, 20.0, 30.0, 60.0),
    "r_centre": (0.0, 7.0, 12.0, 20.0, 30.0, 100.0),
    "speed": (0.0, 1.0, 5.0, 9.0, 20.0),
    "rel_heading": (0.0, 0.3, 1.2, 1.9, 2.8, 3.2),
    "ego_speed": (0.0, 1.0, 6.0, 9.0, 11.0),
}


def imminent(obs: dict, rule) -> dict | None:
    """Features of the full-speed profile's first conflict, or None if it has none."""
    conflict = rule.last_conflicts[0][0] if rule.last_conflicts is not None else None
    if conflict is None or not conflict.any():
        return None
    first = np.where(conflict, rule.last_first[0], np.inf)
    i = int(np.argmin(first))
    state, nb = obs["state"], obs["neighbours"]
    rel = nb[i, 5] - state[2]
    return {
        "t_first": float(first[i]),
        "dist": float(np.hypot(*(nb[i, 1:3] - state[:2]))),
        "r_centre": float(np.hypot(*nb[i, 1:3])),
        "speed": float(np.hypot(*nb[i, 3:5])),
        "rel_heading": float(abs(np.arctan2(np.sin(rel), np.cos(rel)))),
        "ego_speed": float(state[3]),
        "conflicts": int(conflict.sum()),
    }


def scene(obs: dict, rule) -> list[float]:
    """The whole observed scene: the ego's state, each neighbour slot (presence, x, y, vx, vy, heading;
    world frame, junction centre at the origin) and the first-conflict time of each neighbour under each
    candidate profile (the horizon plus one where it has none)."""
    conflict = rule.last_conflicts[0]
    first = np.where(conflict, rule.last_first, rule.horizon + 1.0)
    return [float(x) for x in np.concatenate([obs["state"], obs["neighbours"].ravel(), first.ravel()])]


def branch(env, obs, commit: float, then: str, seed: int) -> str:
    """Outcome of a copy of the world where the ego drives on blind for ``commit`` s, then ``then``."""
    world = copy.deepcopy(env)
    blind = LaneFollow(speed=10.0, gain=2.0)
    after = blind
    if then != "lane_follow":
        after = mabench.make_agent(then, world.observation_space("ego"), world.action_space("ego"))
        after.reset("ego", seed)
    t = 0
    while True:
        agent = blind if t * DT < commit else after
        obs, _, term, trunc, info = world.step({"ego": agent.act(obs["ego"])})
        t += 1
        if term["ego"] or trunc["ego"]:
            return info["ego"]["outcome"]


def main(argv=None) -> None:
    p = dev_parser(__doc__)
    p.add_argument("--every", type=int, default=3, help="control steps between samples")
    p.add_argument("--commit", type=float, default=13.0, help="[s] driving on blind before --then")
    p.add_argument("--then", default="lane_follow", help="agent after the commit (lane_follow or mpc_plus)")
    p.add_argument("--summarise", nargs="+", metavar="FILE", help="only summarise the samples of earlier runs")
    p.add_argument("--scene", action="store_true", help="also record the whole scene (for go_now_classifier.py)")
    args = p.parse_args(argv)
    if args.summarise:
        samples = [json.loads(line) for name in args.summarise for line in open(name) if line.startswith("{")]
        print(f"# {len(samples)} samples of {' '.join(args.summarise)}")
        summarise(samples)
        return
    env = mabench.make(args.scenario)
    agent = mabench.make_agent("mpc_plus", env.observation_space("ego"), env.action_space("ego"))
    samples = []
    episodes = collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        obs, _ = env.reset(seed=seed)
        agent.reset("ego", seed)
        last, rows, k = -args.every, [], 0
        while True:
            action = agent.act(obs["ego"])
            state = obs["ego"]["state"]
            feats = imminent(obs["ego"], agent.collision)
            near = np.hypot(state[0], state[1]) < NEAR_JUNCTION and state[1] > THROUGH_Y
            if feats is not None and near and k - last >= args.every:
                last = k
                if args.scene:
                    feats["scene"] = scene(obs["ego"], agent.collision)
                feats["go"] = branch(env, obs, args.commit, args.then, seed)
                feats["seed"], feats["t"] = seed, round(k * DT, 1)
                rows.append(feats)
            obs, _, term, trunc, info = env.step({"ego": action})
            k += 1
            if term["ego"] or trunc["ego"]:
                break
        ended = info["ego"]["outcome"]
        episodes[ended] += 1
        for row in rows:
            row["episode"] = ended
            print(json.dumps(row), flush=True)
        samples += rows
    print(f"# {args.scenario}, seeds {args.seed}-{args.seed + args.episodes - 1}: mpc_plus {dict(episodes)}")
    print(f"# drive on blind for {args.commit} s, then {args.then}; {len(samples)} samples")
    summarise(samples)


def summarise(samples: list[dict]) -> None:
    """Branch outcomes (collision / success / timeout shares) per bin of each feature."""

    def line(label, rows):
        c = collections.Counter(r["go"] for r in rows)
        n = len(rows)
        shares = " ".join(f"{o} {c[o] / n:.2f}" for o in ("collision", "success", "timeout"))
        print(f"#   {label:<22} n {n:5d}  {shares}")

    line("all", samples)
    line("in timed-out episodes", [r for r in samples if r["episode"] == "timeout"])
    for name, edges in BINS.items():
        print(f"# by {name}")
        for lo, hi in zip(edges[:-1], edges[1:], strict=False):
            rows = [r for r in samples if lo <= r[name] < hi]
            if rows:
                line(f"[{lo:g}, {hi:g})", rows)


if __name__ == "__main__":
    main()
