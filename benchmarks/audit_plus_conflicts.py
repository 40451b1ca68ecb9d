"""Are `mpc_plus`'s conflicts real? An audit of its constant-velocity prediction (docs/mpc_plus.md).

At every control step where the rule's full-speed profile meets a conflict, each conflicting
car's *real* motion over the rule's horizon (recorded from the simulator afterwards) is run
through the same close-pair test, with the ego timing of that profile. A step is "real" when at
least one of its conflicts really happened; otherwise every conflict was a false alarm, sorted by
what the car did instead: ``braked`` (its speed fell below half), ``turned`` (its heading changed
by more than 20 degrees), ``other``. Steps closer than the horizon to the episode's end are not
judged. The cars' real motion is the one they had with the ego as it drove (waiting), so a car
that would have braked for a moving ego counts as a real conflict.

    python benchmarks/audit_plus_conflicts.py --scenario intersection-hard --seed 5000 --episodes 60

prints one JSON line per episode and a summary over the timeouts (use seeds below 10,000, outside
the leaderboards').
"""

from __future__ import annotations

import collections
import json

import numpy as np
from _dev import dev_parser

import mabench
from mabench.agents.mpc.plus import _plan_kernel, profile_times
from mabench.conflicts import _arc_length


def _really_conflicts(col, path, headings, times, row, real) -> bool:
    """The rule's close-pair test on the car's recorded motion ``real`` (m, 3) instead of its prediction."""
    conflict, _, _, _ = _plan_kernel(
        path,
        headings,
        row[None],
        real[None],
        col.dt,
        col.time_gap,
        col.radius,
        col.d_along,
        col.d_across,
        times,
        times,
        True,
    )
    return bool(conflict[0, 0])


def episode(env, agent, seed: int) -> dict:
    col = agent.collision
    m = int(round(col.horizon / col.dt)) + 1
    obs, _ = env.reset(seed=seed)
    agent.reset("ego", seed)
    tracks: dict[int, dict[int, tuple]] = collections.defaultdict(dict)
    events = []
    t = 0
    while True:
        for v in env.world.road.vehicles:
            tracks[id(v)][t] = (v.position[0], v.position[1], v.heading, v.speed)
        o = obs["ego"]
        action = agent.act(o)
        conflict = col.last_conflicts[0]
        if conflict[0].any():
            nb = o["neighbours"]
            path = np.ascontiguousarray(o["route"][:, :2])
            headings = np.ascontiguousarray(o["route"][:, 2])
            v_cruise = max(float(np.min(o["route"][:, 3])), 1.0)
            times = profile_times(
                _arc_length(path), max(float(o["state"][3]), 0.0), col.levels[:1] * v_cruise, col.accel, col.decel
            )
            for i in np.nonzero(conflict[0])[0]:
                vid = next(
                    (id(v) for v in env.world.road.vehicles if np.allclose(v.position, nb[i, 1:3], atol=1e-6)), None
                )
                events.append((t, vid, path, headings, times, nb[i].copy()))
        obs, _, term, trunc, info = env.step({"ego": action})
        t += 1
        if term["ego"] or trunc["ego"]:
            break
    steps: dict[int, set] = collections.defaultdict(set)
    for t0, vid, path, headings, times, row in events:
        if t0 + m > t or vid is None:
            continue
        pts = [tracks[vid].get(t0 + j) for j in range(m)]
        real = np.array([(p[0], p[1], p[2]) if p else (1e6, 1e6, 0.0) for p in pts])
        speeds = [p[3] for p in pts if p]
        turn = abs(np.angle(np.exp(1j * (pts[len(speeds) - 1][2] - pts[0][2]))))
        if _really_conflicts(col, path, headings, times, row, real):
            kind = "real"
        elif speeds[0] > 1.0 and min(speeds) < 0.5 * speeds[0]:
            kind = "braked"
        elif turn > np.radians(20):
            kind = "turned"
        else:
            kind = "other"
        steps[t0].add(kind)
    judged = collections.Counter("real" if "real" in kinds else "+".join(sorted(kinds)) for kinds in steps.values())
    return {"seed": seed, "outcome": info["ego"]["outcome"], "steps": t, "judged_steps": dict(judged)}


def main() -> None:
    ap = dev_parser(__doc__.splitlines()[0], episodes=60)
    args = ap.parse_args()
    env = mabench.make(args.scenario)
    agent = mabench.make_agent("mpc_plus", env.observation_space("ego"), env.action_space("ego"))
    records = []
    for seed in range(args.seed, args.seed + args.episodes):
        records.append(episode(env, agent, seed))
        print(json.dumps(records[-1]), flush=True)
    outcomes = collections.Counter(r["outcome"] for r in records)
    total = collections.Counter()
    for r in records:
        if r["outcome"] == "timeout":
            total.update(r["judged_steps"])
    n = sum(total.values())
    print(f"outcomes: {dict(outcomes)}")
    print(f"steps with a full-speed conflict in the {outcomes['timeout']} timeouts: {n}")
    for kind, count in total.most_common():
        print(f"  {kind:<20} {count:6d}  {100 * count / max(n, 1):5.1f} %")


if __name__ == "__main__":
    main()
