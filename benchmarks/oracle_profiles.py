"""How many intersection episodes can be passed at the road's limit? A clairvoyant bound (docs/mpc_plus.md).

For each seed, the episode is replayed from its reset under each of 25 open-loop speed profiles
of a pure-pursuit route follower (``lane_follow``) that never exceeds ``--v-max``:

- ``go``: drive at ``v_max``;
- ``wait t0``: drive at ``v_max``, brake (3 m/s^2) to stand ``--stop`` m from the junction centre,
  and set off at ``v_max`` at t0 = 0.5, 1.0, ..., 9.0 s (or once past the stop point);
- ``cruise v``: a constant 4, 5, ..., 9 m/s.

The traffic reacts to each replay as it would to any ego, and the first profile that succeeds
(own exit, no collision) is kept: an episode is "passable" when one does.

``--method search`` searches closed sequences instead: every 0.5 s the follower picks a target
speed of 10, 7, 4 or 0 m/s (braking and accelerating at the action bound, 5 m/s^2), depth first,
fastest first, from a copy of the world at each decision (``copy.deepcopy``), backtracking from
every collision, wrong exit or timeout, until a sequence succeeds or ``--budget`` decision
intervals have been simulated (an episode the budget runs out on counts as not passable: the
search gives a lower bound on the passable share). The profiles know the
future (each is tried against the real traffic), so no causal agent restricted to them does
better; a closed-loop agent may pass an episode no open-loop profile passes. ``mpc_plus`` runs the
same seeds for comparison.

    python benchmarks/oracle_profiles.py --scenario intersection-hard --seed 5000 --episodes 100
    python benchmarks/oracle_profiles.py --method search --seed 5000 --episodes 100
    python benchmarks/oracle_profiles.py --method go --seed 5000 --episodes 100

``--method go`` drives only the ``go`` profile, twice: as above, and with the ego invisible to the
traffic (the traffic's IDM and highway-env's priority rule run as if the ego were not on the road;
collisions still count), to tell episodes the traffic lets the ego through from ones it never meets it in.
Where ``go`` succeeds and the agent times out, the row also says where the agent first slowed and for
which conflicts (``first_slowdown``).

prints one JSON line per episode and a summary (use seeds below 10,000, outside the leaderboards').
"""

from __future__ import annotations

import collections
import contextlib
import copy
import json

import numpy as np
from _dev import dev_parser, outcome

import mabench
from mabench.agents.baselines import LaneFollow
from mabench.scenarios import fast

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


@contextlib.contextmanager
def invisible(env):
    """While inside, the traffic decides (``Road.act``, ``enforce_road_rules``) as if the ego of
    ``env`` (the one of its latest reset) were not on the road; the ego itself acts as usual and
    collisions are checked as usual."""
    act, rules = fast.FastRoad.act, fast.FastRegulatedRoad.enforce_road_rules

    def without(road, method):
        everyone, ego = road.vehicles, env.vehicles["ego"]
        road.vehicles = [v for v in everyone if v is not ego]
        try:
            method(road)
        finally:
            road.vehicles = everyone

    def ghost_act(road):
        without(road, act)
        ego = env.vehicles["ego"]
        if ego in road.vehicles:
            ego.act()

    fast.FastRoad.act = ghost_act
    fast.FastRegulatedRoad.enforce_road_rules = lambda road: without(road, rules)
    try:
        yield
    finally:
        fast.FastRoad.act, fast.FastRegulatedRoad.enforce_road_rules = act, rules


def go_outcome(env, seed: int, v_max: float, ghost: bool) -> str:
    """The outcome of the ``go`` profile on ``seed``, the ego seen by the traffic or not."""
    with invisible(env) if ghost else contextlib.nullcontext():
        return outcome(env, ProfileFollower("go", 0.0, v_max, 0.0), seed)


def first_slowdown(env, agent, seed: int, v_max: float) -> dict:
    """Where ``agent`` (an MPC with a profile rule) first leaves its fastest profile on ``seed``:
    the time, and for each neighbour it then conflicts with at full speed, the time of that
    first conflict, its speed, and its speed 3 s later in a copy of the world where the ego goes
    on at ``v_max`` (matched by position)."""
    obs, _ = env.reset(seed=seed)
    agent.reset("ego", seed)
    rule = agent.collision
    t = 0
    while True:
        action = agent.act(obs["ego"])
        if rule.level > 0:
            break
        obs, _, term, trunc, _ = env.step({"ego": action})
        t += 1
        if term["ego"] or trunc["ego"]:
            return {"t": None}
    nb, conflict, first = obs["ego"]["neighbours"], rule.last_conflicts[0], rule.last_first
    world = copy.deepcopy(env)
    ego = world.vehicles["ego"]
    cars = {
        i: min((v for v in ego.road.vehicles if v is not ego), key=lambda v: np.hypot(*(v.position - nb[i, 1:3])))
        for i in range(len(nb))
        if nb[i, 0] > 0.5 and conflict[0, i]
    }
    follower, o = ProfileFollower("go", 0.0, v_max, 0.0), obs
    follower.reset("ego", seed)
    for _ in range(30):
        o, _, term, trunc, _ = world.step({"ego": follower.act(o["ego"])})
        if term["ego"] or trunc["ego"]:
            break
    return {
        "t": round(t * DT, 1),
        "conflicts": [
            {
                "first_s": round(float(first[0, i]), 1),
                "speed": round(float(np.hypot(*nb[i, 3:5])), 1),
                "speed_3s": round(float(c.speed), 1),
            }
            for i, c in cars.items()
        ],
    }


SEARCH_SPEEDS = (10.0, 7.0, 4.0, 0.0)  #: [m/s] target speeds of ``--method search``, tried in this order
SEARCH_STEPS = 5  #: control steps per decision (0.5 s)


def search(env, seed: int, budget: int, speeds=SEARCH_SPEEDS) -> tuple[list[float] | None, int]:
    """Depth-first search for a succeeding sequence of target speeds (module doc): the sequence
    (one speed per 0.5 s) or None, and the number of decision intervals simulated."""
    obs, _ = env.reset(seed=seed)
    used = 0

    def interval(world, observation, speed):
        follower = LaneFollow(speed=speed, gain=2.0)
        for _ in range(SEARCH_STEPS):
            observation, _, term, trunc, info = world.step({"ego": follower.act(observation["ego"])})
            if term["ego"] or trunc["ego"]:
                return observation, info["ego"]["outcome"]
        return observation, None

    def dfs(world, observation, path):
        nonlocal used
        for speed in speeds:
            if used >= budget:
                return None
            used += 1
            branch = copy.deepcopy(world)
            after, ended = interval(branch, observation, speed)
            if ended == "success":
                return path + [speed]
            if ended is None:
                found = dfs(branch, after, path + [speed])
                if found is not None:
                    return found
        return None

    return dfs(env, obs, []), used


def main(argv=None) -> None:
    p = dev_parser(__doc__)
    p.add_argument("--v-max", type=float, default=10.0, help="[m/s] the profiles' top speed (the limit)")
    p.add_argument("--stop", type=float, default=17.0, help="[m] stop point, from the junction centre")
    p.add_argument("--agent", default="mpc_plus", help="agent run on the same seeds for comparison")
    p.add_argument("--method", choices=("profiles", "search", "go"), default="profiles")
    p.add_argument("--budget", type=int, default=2000, help="decision intervals per episode (--method search)")
    args = p.parse_args(argv)
    env = mabench.make(args.scenario)
    agent = mabench.make_agent(args.agent, env.observation_space("ego"), env.action_space("ego"))
    table = collections.Counter()
    invisible_table = collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        found, row = None, {"seed": seed}
        if args.method == "go":
            row["go"] = go_outcome(env, seed, args.v_max, ghost=False)
            row["go_invisible"] = go_outcome(env, seed, args.v_max, ghost=True)
            found = row["go"] == "success" or None
        elif args.method == "search":
            speeds = tuple(min(v, args.v_max) for v in SEARCH_SPEEDS)
            found, row["intervals"] = search(env, seed, args.budget, speeds)
            row["speeds"] = found
        else:
            for kind, t0, speed in profiles(args.v_max):
                if outcome(env, ProfileFollower(kind, t0, speed, args.stop), seed) == "success":
                    found = {"kind": kind, "t0": t0, "speed": speed}
                    break
            row["passable_profile"] = found
        row[args.agent] = ended = outcome(env, agent, seed)
        if args.method == "go":
            invisible_table[(row["go"], row["go_invisible"], ended)] += 1
            if row["go"] == "success" and ended == "timeout":
                row["first_slowdown"] = first_slowdown(env, agent, seed, args.v_max)
        table[(found is not None, ended)] += 1
        print(json.dumps(row), flush=True)
    n = args.episodes
    passable = sum(v for (ok, _), v in table.items() if ok)
    agent_only = sum(v for (ok, o), v in table.items() if not ok and o == "success")
    what = {"search": f"search (budget {args.budget})", "go": "go only"}.get(args.method, "profiles")
    print(f"# {args.scenario}, seeds {args.seed}-{args.seed + n - 1}, {what} at most {args.v_max} m/s")
    print(
        f"# {dict(search='the search', go='go').get(args.method, 'a profile')} passes {passable} of {n}; "
        f"{args.agent} passes {agent_only} of the others: {passable + agent_only} known passable"
    )
    for (ok, o), v in sorted(table.items()):
        print(f"#   {'passable' if ok else 'no profile'} & {args.agent} {o}: {v}")
    if args.method == "go":
        for k, v in sorted(invisible_table.items()):
            print(f"#   go {k[0]}, go invisible {k[1]}, {args.agent} {k[2]}: {v}")


if __name__ == "__main__":
    main()
