"""How many intersection episodes can be passed at the road's limit? A clairvoyant bound (docs/mpc_plus.md).

For each seed, the episode is replayed from its reset under each of 25 open-loop speed profiles
of a pure-pursuit route follower (``lane_follow``) that never exceeds ``--v-max``:

- ``go``: drive at ``v_max``;
- ``wait t0``: drive at ``v_max``, brake (3 m/s^2) to stand ``--stop`` m from the junction centre,
  and set off at ``v_max`` at t0 = 0.5, 1.0, ..., 9.0 s (or once past the stop point);
- ``cruise v``: a constant 4, 5, ..., 9 m/s.

The traffic reacts to each replay as it would to any ego, and the first profile that succeeds
(own exit, no collision) is kept: an episode is "passable" when one does. The profiles know the
future (each is tried against the real traffic), so no causal agent restricted to them does
better; a closed-loop agent may pass an episode no open-loop profile passes. ``mpc_plus`` runs the
same seeds for comparison.

    python benchmarks/oracle_profiles.py --scenario intersection-hard --seed 5000 --episodes 100

prints one JSON line per episode and a summary (use seeds below 10,000, outside the leaderboards').
"""

from __future__ import annotations

import argparse
import collections
import json

import numpy as np

import mabench
from mabench.agents.baselines import LaneFollow

DT = 0.1  #: [s] control step
DECEL = 3.0  #: [m/s^2] braking to the stop point


def profiles(v_max: float) -> list[tuple[str, float, float]]:
    """(kind, t0 [s], speed [m/s]) of every profile, in the order they are tried."""
    return (
        [("go", 0.0, v_max)]
        + [("wait", float(t0), v_max) for t0 in np.arange(0.5, 9.01, 0.5)]
        + [("cruise", 0.0, float(v)) for v in range(4, 10)]
    )


class ProfileFollower(LaneFollow):
    """The route follower under one open-loop profile (module doc): ``wait`` stands at ``stop`` m
    from the junction centre until ``t0``; the others drive ``speed`` throughout."""

    def __init__(self, kind: str, t0: float, speed: float, stop: float):
        super().__init__(speed=speed)
        self.kind, self.t0, self.v, self.stop = kind, t0, speed, stop

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        self.t, self.released = 0, self.kind != "wait"

    def act(self, observation):
        d = float(np.hypot(observation["state"][0], observation["state"][1]))  # to the junction centre
        if not self.released and (self.t * DT >= self.t0 or d < self.stop - 2.0):
            self.released = True
        self.speed = self.v if self.released else min(self.v, np.sqrt(2 * DECEL * max(d - self.stop, 0.0)))
        self.t += 1
        return super().act(observation)


def outcome(env, agent, seed: int) -> str:
    """The ego's outcome of one episode of ``agent`` on ``seed``."""
    obs, _ = env.reset(seed=seed)
    agent.reset("ego", seed)
    while True:
        obs, _, term, trunc, info = env.step({"ego": agent.act(obs["ego"])})
        if term["ego"] or trunc["ego"]:
            return info["ego"]["outcome"]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenario", default="intersection-hard")
    p.add_argument("--seed", type=int, default=5000)
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--v-max", type=float, default=10.0, help="[m/s] the profiles' top speed (the limit)")
    p.add_argument("--stop", type=float, default=17.0, help="[m] stop point, from the junction centre")
    p.add_argument("--agent", default="mpc_plus", help="agent run on the same seeds for comparison")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    agent = mabench.make_agent(args.agent, env.observation_space("ego"), env.action_space("ego"))
    table = collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        found = None
        for kind, t0, speed in profiles(args.v_max):
            if outcome(env, ProfileFollower(kind, t0, speed, args.stop), seed) == "success":
                found = {"kind": kind, "t0": t0, "speed": speed}
                break
        ended = outcome(env, agent, seed)
        table[(found is not None, ended)] += 1
        print(json.dumps({"seed": seed, "passable_profile": found, args.agent: ended}), flush=True)
    n = args.episodes
    passable = sum(v for (ok, _), v in table.items() if ok)
    agent_only = sum(v for (ok, o), v in table.items() if not ok and o == "success")
    print(f"# {args.scenario}, seeds {args.seed}-{args.seed + n - 1}, profiles at most {args.v_max} m/s")
    print(
        f"# a profile passes {passable} of {n}; {args.agent} passes {agent_only} of the others: {passable + agent_only} known passable"
    )
    for (ok, o), v in sorted(table.items()):
        print(f"#   {'passable' if ok else 'no profile'} & {args.agent} {o}: {v}")


if __name__ == "__main__":
    main()
