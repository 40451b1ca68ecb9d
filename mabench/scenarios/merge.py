"""Highway on-ramp merge (highway-env ``merge-v0`` road), the ego starting on the ramp.

============== ==================================================================
ids            ``merge-easy``, ``merge-moderate``, ``merge-hard`` (1 / 2 / 4 highway vehicles);
               ``merge-paper`` (the published code's merge, for the reproduction table only)
agents         ``ego``: on the on-ramp (lane j->k, 110 m along, 20 m/s), must merge into
               the highway's right lane; ``agent_i``: kinematic cars on the highway
traffic        highway-env IDM (with MOBIL lane changes) vehicles on the right lane, placed
               so they reach the merge area 5-15 s into the episode (see below);
               ``merge-paper``: the published six, fast (see below)
timing         10 Hz control, 30 Hz physics, 200 control steps (20 s);
               ``merge-paper``: 600 control steps (60 s, see below)
success        past the end of the merge section (x > 370 m) on the highway;
               ``merge-paper``: x > 370 m, no lane check (the published code's test)
============== ==================================================================

highway-env's ``merge-v0`` puts the ego on the highway, has no time limit and crashes with
2-D continuous actions, so only its road (``MergeEnv._make_road``, with the obstacle at the
end of the ramp) is reused. Traffic placement is ours: highway-env's fixed positions and
30 m/s speeds let every vehicle pass the merge before a car on the ramp gets there, which
makes density meaningless. Here each highway vehicle gets a speed in ``TRAFFIC_SPEED`` and a
start such that it reaches x = 250 m at a time drawn from ``ARRIVAL_WINDOW``, on the right
lane, at least ``MIN_GAP`` from any other vehicle.

``merge-paper`` (``traffic="published"``, ``success_lane_check=False``) is the merge of the
authors' published code, which the paper's three merge rows all come from (it reads no
density): the first ``highway_vehicles`` (6) of ``PUBLISHED_TRAFFIC``, IDM cars at
x = 30, 90, 70, 5 m (each on a random highway lane) and 200, 260 m (right lane), each
position +-5 m and speed +-1 m/s uniform at random (30, 29, 31, 31.5, 29, 28 m/s), drawn
from the scenario's seeded generator. This traffic starts fast (highway-env's IDM then clips
its target speed at the lanes' 20 m/s limit: about 20-22 m/s after 2 s; docs/decisions.md);
mabench's own merges place slower traffic so that it meets the ego, and stay the benchmark's
merge. The published code has no time limit; 600 steps (60 s) never binds: at
even 10 m/s the ego covers the 260 m to x = 370 m in 26 s. With ``controlled_vehicles > 1``
a published car within ``MIN_GAP`` of a controlled highway car is left out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from mabench.errors import MabenchError
from mabench.scenarios.base import Scenario, World
from mabench.scenarios.config import ScenarioConfig, param
from mabench.scenarios.fast import FastIDMVehicle, FastWorld
from mabench.scenarios.route import Route, lane_points

EGO_START = 110.0  #: [m] along the ramp lane j->k
EGO_SPEED = 20.0  #: [m/s]
SUCCESS_X = 370.0  #: [m]
MERGE_LENGTH = 50.0  #: [m] along b->c over which the ego's route blends from the ramp to the right lane
TRAFFIC_SPEED = (12.0, 16.0)  #: [m/s] highway vehicles' initial (and IDM target) speed
ARRIVAL_WINDOW = (5.0, 15.0)  #: [s] when a highway vehicle reaches the merge area (x = 250 m)
MERGE_AREA_X = 250.0  #: [m]
MIN_GAP = 15.0  #: [m] between initial positions
ROUTE_EXTENSION = 60.0  #: [m]
#: the published code's highway traffic: (x [m], lane id or None for a random highway lane, speed [m/s]),
#: each x +-``PUBLISHED_POSITION_NOISE`` and speed +-``PUBLISHED_SPEED_NOISE`` uniform
PUBLISHED_TRAFFIC = (
    (30.0, None, 30.0),
    (90.0, None, 29.0),
    (70.0, None, 31.0),
    (5.0, None, 31.5),
    (200.0, 1, 29.0),
    (260.0, 1, 28.0),
)
PUBLISHED_POSITION_NOISE = 5.0  #: [m]
PUBLISHED_SPEED_NOISE = 1.0  #: [m/s]


class MergeWorld(World, MergeEnv):
    """highway-env's merge road, used for its road only."""


class FastMergeWorld(FastWorld, MergeWorld):
    """:class:`MergeWorld` on mabench's fast road classes (``fast=True``)."""


@dataclass(frozen=True)
class MergeConfig(ScenarioConfig):
    episode_steps: int = param(200, "episode limit [control steps] (20 s)", 1, 100_000)
    highway_vehicles: int = param(4, "IDM vehicles on the highway (published traffic: the first n of its 6)", 0, 12)
    traffic: str = param(
        "mabench",
        "highway traffic: 'mabench' (slower cars that meet the ego) or 'published' "
        "(the published code's six fast cars)",
        choices=("mabench", "published"),
    )
    success_lane_check: bool = param(
        True, "success needs the highway lane c->d besides x > 370 m (the published code: no check)"
    )

    def __post_init__(self):
        super().__post_init__()
        if self.traffic == "published" and self.highway_vehicles > len(PUBLISHED_TRAFFIC):
            raise MabenchError(
                f"traffic='published' has {len(PUBLISHED_TRAFFIC)} highway vehicles, "
                f"got highway_vehicles={self.highway_vehicles}"
            )


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def ramp_route(network) -> Route:
    """Ramp centreline, a smooth blend onto the right lane along b->c, then the right lane."""
    ramp = [network.get_lane(("j", "k", 0)), network.get_lane(("k", "b", 0))]
    ramp_bc, right_bc = network.get_lane(("b", "c", 2)), network.get_lane(("b", "c", 1))
    right_cd = network.get_lane(("c", "d", 1))
    s = np.arange(0.0, right_bc.length, 0.25)
    w = _smoothstep(s / MERGE_LENGTH)[:, None]
    blend = (1 - w) * np.array([ramp_bc.position(si, 0) for si in s]) + w * np.array(
        [right_bc.position(si, 0) for si in s]
    )
    pieces = [lane_points(lane) for lane in ramp] + [blend, lane_points(right_cd)]
    pieces.append(lane_points(right_cd, right_cd.length, right_cd.length + ROUTE_EXTENSION))
    limits = [
        ramp[0].speed_limit,
        ramp[1].speed_limit,
        right_bc.speed_limit,
        right_cd.speed_limit,
        right_cd.speed_limit,
    ]
    route = Route.from_pieces(pieces, speed_limits=limits)
    route.goal_s = float(route.s[np.argmax(route.xy[:, 0] > SUCCESS_X)])
    return route


def highway_route(network, lane_id: int) -> Route:
    lanes = [network.get_lane((a, b, lane_id)) for a, b in (("a", "b"), ("b", "c"), ("c", "d"))]
    pieces = [lane_points(lane) for lane in lanes]
    pieces.append(lane_points(lanes[-1], lanes[-1].length, lanes[-1].length + ROUTE_EXTENSION))
    limits = [lane.speed_limit for lane in lanes] + [lanes[-1].speed_limit]
    route = Route.from_pieces(pieces, speed_limits=limits)
    route.goal_s = float(route.s[np.argmax(route.xy[:, 0] > SUCCESS_X)])
    return route


class MergeScenario(Scenario):
    """Highway on-ramp merge: the ego merges from the ramp into highway traffic."""

    family = "merge"
    description = "highway on-ramp merge, ego starts on the ramp"
    densities = {
        "easy": {"highway_vehicles": 1},
        "moderate": {"highway_vehicles": 2},
        "hard": {"highway_vehicles": 4},
        "paper": {"highway_vehicles": 6, "traffic": "published", "success_lane_check": False, "episode_steps": 600},
    }
    Config = MergeConfig
    config: MergeConfig  # built from Config
    world_class = MergeWorld
    fast_world_class = FastMergeWorld
    render_scale = 3.0  # the merge section around the ego in a 600 px frame
    max_controlled_vehicles = 7  # highway agents start 30 m apart behind x = 200 m

    def _populate(self):
        w = self.world
        w._make_road()
        road, network, rng = w.road, w.road.network, w.np_random
        ramp = network.get_lane(("j", "k", 0))
        ego = Vehicle(road, ramp.position(EGO_START, 0.0), heading=ramp.heading_at(EGO_START), speed=EGO_SPEED)
        road.vehicles.append(ego)
        pairs = [(ego, ramp_route(network))]
        for i in range(1, self.config.controlled_vehicles):
            lane_id = i % 2
            lane = network.get_lane(("a", "b", lane_id))
            s = 200.0 - 30.0 * i  # [m]: agents ahead of the traffic, spaced 30 m
            vehicle = Vehicle(
                road, lane.position(s, 0.0), heading=lane.heading_at(s), speed=float(rng.uniform(*TRAFFIC_SPEED))
            )
            road.vehicles.append(vehicle)
            pairs.append((vehicle, highway_route(network, lane_id)))
        traffic_class = FastIDMVehicle if self.config.fast else IDMVehicle
        if self.config.traffic == "published":
            self._published_traffic(road, traffic_class, [v for v, _ in pairs[1:]])
        else:
            self._mabench_traffic(road, traffic_class)
        return pairs

    def _mabench_traffic(self, road, traffic_class) -> None:
        lane, rng = road.network.get_lane(("a", "b", 1)), self.world.np_random
        for _ in range(self.config.highway_vehicles):
            for _attempt in range(20):
                speed = float(rng.uniform(*TRAFFIC_SPEED))
                x0 = MERGE_AREA_X - speed * float(rng.uniform(*ARRIVAL_WINDOW))
                position = lane.position(x0, 0.0)
                if all(np.linalg.norm(v.position - position) >= MIN_GAP for v in road.vehicles):
                    road.vehicles.append(traffic_class(road, position, heading=lane.heading_at(x0), speed=speed))
                    break

    def _published_traffic(self, road, traffic_class, agents) -> None:
        """The published code's cars, drawn in its order (lane, position, speed per car)."""
        network, rng = road.network, self.world.np_random
        for x, lane_id, speed in PUBLISHED_TRAFFIC[: self.config.highway_vehicles]:
            if lane_id is None:
                lane_id = int(rng.integers(2))
            x = x + float(rng.uniform(-PUBLISHED_POSITION_NOISE, PUBLISHED_POSITION_NOISE))
            speed = speed + float(rng.uniform(-PUBLISHED_SPEED_NOISE, PUBLISHED_SPEED_NOISE))
            first = network.get_lane(("a", "b", lane_id))
            lane = first if x <= first.end[0] else network.get_lane(("b", "c", lane_id))  # a->b ends at x = 230 m
            s = x - lane.start[0]  # [m] along the (straight, eastward) highway lane
            position = lane.position(s, 0.0)
            if any(np.linalg.norm(v.position - position) < MIN_GAP for v in agents):
                continue
            road.vehicles.append(traffic_class(road, position, heading=lane.heading_at(s), speed=speed))

    def _has_succeeded(self, agent: str, vehicle: Vehicle) -> bool:
        if vehicle.position[0] <= SUCCESS_X:
            return False
        return not self.config.success_lane_check or vehicle.lane_index[:2] == ("c", "d")
