"""Highway on-ramp merge (highway-env ``merge-v0`` road), the ego starting on the ramp.

============== ==================================================================
ids            ``merge-easy``, ``merge-moderate``, ``merge-hard`` (1 / 2 / 4 highway vehicles)
agents         ``ego``: on the on-ramp (lane j->k, 110 m along, 20 m/s), must merge into
               the highway's right lane; ``agent_i``: kinematic cars on the highway
traffic        highway-env IDM (with MOBIL lane changes) vehicles on the right lane, placed
               so they reach the merge area 5-15 s into the episode (see below)
timing         10 Hz control, 30 Hz physics, 200 control steps (20 s)
success        past the end of the merge section (x > 370 m) on the highway
============== ==================================================================

highway-env's ``merge-v0`` puts the ego on the highway, has no time limit and crashes with
2-D continuous actions, so only its road (``MergeEnv._make_road``, with the obstacle at the
end of the ramp) is reused. Traffic placement is ours: highway-env's fixed positions and
30 m/s speeds let every vehicle pass the merge before a car on the ramp gets there, which
makes density meaningless. Here each highway vehicle gets a speed in ``TRAFFIC_SPEED`` and a
start such that it reaches x = 250 m at a time drawn from ``ARRIVAL_WINDOW``, on the right
lane, at least ``MIN_GAP`` from any other vehicle.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.envs.merge_env import MergeEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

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


class MergeWorld(World, MergeEnv):
    """highway-env's merge road, used for its road only."""


class FastMergeWorld(FastWorld, MergeWorld):
    """:class:`MergeWorld` on mabench's fast road classes (``fast=True``)."""


@dataclass(frozen=True)
class MergeConfig(ScenarioConfig):
    episode_steps: int = param(200, "episode limit [control steps] (20 s)", 1, 100_000)
    highway_vehicles: int = param(4, "IDM vehicles on the highway", 0, 12)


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
    blend = (1 - w) * np.array([ramp_bc.position(si, 0) for si in s]) + w * np.array([right_bc.position(si, 0) for si in s])
    pieces = [lane_points(lane) for lane in ramp] + [blend, lane_points(right_cd)]
    pieces.append(lane_points(right_cd, right_cd.length, right_cd.length + ROUTE_EXTENSION))
    limits = [ramp[0].speed_limit, ramp[1].speed_limit, right_bc.speed_limit, right_cd.speed_limit, right_cd.speed_limit]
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
    densities = {"easy": {"highway_vehicles": 1}, "moderate": {"highway_vehicles": 2}, "hard": {"highway_vehicles": 4}}
    Config = MergeConfig
    world_class = MergeWorld
    fast_world_class = FastMergeWorld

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
            vehicle = Vehicle(road, lane.position(s, 0.0), heading=lane.heading_at(s), speed=float(rng.uniform(*TRAFFIC_SPEED)))
            road.vehicles.append(vehicle)
            pairs.append((vehicle, highway_route(network, lane_id)))
        lane = network.get_lane(("a", "b", 1))
        traffic_class = FastIDMVehicle if self.config.fast else IDMVehicle
        for _ in range(self.config.highway_vehicles):
            for _attempt in range(20):
                speed = float(rng.uniform(*TRAFFIC_SPEED))
                x0 = MERGE_AREA_X - speed * float(rng.uniform(*ARRIVAL_WINDOW))
                position = lane.position(x0, 0.0)
                if all(np.linalg.norm(v.position - position) >= MIN_GAP for v in road.vehicles):
                    road.vehicles.append(traffic_class(road, position, heading=lane.heading_at(x0), speed=speed))
                    break
        return pairs

    def _has_succeeded(self, agent: str, vehicle: Vehicle) -> bool:
        return vehicle.position[0] > SUCCESS_X and vehicle.lane_index[:2] == ("c", "d")
