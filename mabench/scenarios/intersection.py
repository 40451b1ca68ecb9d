"""Unsignalized four-way intersection (highway-env ``intersection-v0`` road and traffic).

============== ==================================================================
ids            ``intersection-easy``, ``-moderate``, ``-hard`` (paper Section IV-A),
               ``intersection-extreme`` (the published code's hardest level)
agents         ``ego`` (south approach o0, left turn to exit o1, paper Fig. 4);
               ``agent_i`` for i < ``controlled_vehicles``: approach o(i mod 4),
               a random other exit
traffic        highway-env IDM vehicles from all four approaches, random routes;
               at reset highway-env's ``_make_vehicles(initial_vehicle_count)``: n - 1
               placement attempts kept with probability 0.6, 15 m apart, plus one car
               going straight, minus those within 20 m of the ego (hard: 4.6 cars on
               average, ``benchmarks/traffic_counts.py``); then a spawn attempt each
               step with ``spawn_probability``; they do not avoid agents deliberately
timing         10 Hz control, 30 Hz physics, 130 control steps (13 s)
success        on the agent's own exit lane, at least 25 m past its start
               (highway-env's ``has_arrived`` accepts any exit: not used)
wrong_exit     the same on any other exit lane, after passing through the junction
               (terminal; the paper's success counts it)
============== ==================================================================

The traffic set-up is highway-env's own ``IntersectionEnv._make_road`` / ``_make_vehicles`` /
``_spawn_vehicle`` / ``_clear_vehicles``, run unchanged; only the ego is ours (a kinematic
``Vehicle`` driven by raw controls).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from highway_env.envs.intersection_env import IntersectionEnv
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from mabench.scenarios.base import Scenario, World
from mabench.scenarios.config import ScenarioConfig, param
from mabench.scenarios.fast import FastIDMMixin, FastWorld
from mabench.scenarios.route import Route, lane_points

EXIT_DISTANCE = 25.0  #: [m] along the exit lane that counts as arrived (highway-env's value)
ROUTE_EXTENSION = 60.0  #: [m] of straight road after the exit, so the look-ahead never runs out


class IntersectionIDM(IDMVehicle):
    """IDM with the intersection's parameters.

    ``IntersectionEnv._make_vehicles`` writes these onto the traffic class; giving it its
    own class keeps them from leaking into other scenarios run in the same process.
    """

    DISTANCE_WANTED = 7.0  # [m]
    COMFORT_ACC_MAX = 6.0  # [m/s^2]
    COMFORT_ACC_MIN = -3.0  # [m/s^2]


class FastIntersectionIDM(FastIDMMixin, IntersectionIDM):
    """:class:`IntersectionIDM` with mabench's fast IDM (``fast=True``)."""


class IntersectionWorld(World, IntersectionEnv):
    """highway-env's intersection, used for its road and traffic only."""


class FastIntersectionWorld(FastWorld, IntersectionWorld):
    """:class:`IntersectionWorld` on mabench's fast road classes (``fast=True``)."""


@dataclass(frozen=True)
class IntersectionConfig(ScenarioConfig):
    episode_steps: int = param(130, "episode limit [control steps] (13 s)", 1, 100_000)
    initial_vehicle_count: int = param(
        10, "highway-env's n: n - 1 placement attempts at reset (probability 0.6, 15 m apart) plus one car", 0, 50
    )
    spawn_probability: float = param(0.6, "probability of a new traffic vehicle each control step", 0.0, 1.0)


def intersection_route(network, origin: int, destination: int) -> Route:
    """Centreline route from approach ``o<origin>`` through the junction to exit ``o<destination>``."""
    lanes = [
        network.get_lane((f"o{origin}", f"ir{origin}", 0)),
        network.get_lane((f"ir{origin}", f"il{destination}", 0)),
        network.get_lane((f"il{destination}", f"o{destination}", 0)),
    ]
    exit_lane = lanes[-1]
    pieces = [lane_points(lane) for lane in lanes]
    pieces.append(lane_points(exit_lane, exit_lane.length, exit_lane.length + ROUTE_EXTENSION))
    goal = lanes[0].length + lanes[1].length + EXIT_DISTANCE
    limits = [lane.speed_limit for lane in lanes] + [exit_lane.speed_limit]
    return Route.from_pieces(pieces, goal_s=goal, speed_limits=limits)


class IntersectionScenario(Scenario):
    """Unsignalized 4-way intersection: the ego turns left through dense IDM traffic."""

    family = "intersection"
    description = "unsignalized 4-way intersection, ego turns left from the south"
    densities = {
        "easy": {"initial_vehicle_count": 2, "spawn_probability": 0.1},
        "moderate": {"initial_vehicle_count": 5, "spawn_probability": 0.3},
        "hard": {"initial_vehicle_count": 10, "spawn_probability": 0.6},
        "extreme": {"initial_vehicle_count": 15, "spawn_probability": 0.9},
    }
    Config = IntersectionConfig
    config: IntersectionConfig  # built from Config
    world_class = IntersectionWorld
    fast_world_class = FastIntersectionWorld
    EGO_DESTINATION = 1  # exit o1: a left turn from o0
    render_scale = 7.15  # the whole junction in a 600 px frame
    render_centre = (0.0, 0.0)  # the junction, as in the paper's Fig. 4

    def _world_config(self) -> dict:
        return {
            **super()._world_config(),
            "other_vehicles_type": f"{__name__}.{'FastIntersectionIDM' if self.config.fast else 'IntersectionIDM'}",
            "initial_vehicle_count": self.config.initial_vehicle_count,
            "spawn_probability": self.config.spawn_probability,
            "controlled_vehicles": 1,
            "destination": f"o{self.EGO_DESTINATION}",
        }

    def _populate(self):
        w = self.world
        w._make_road()
        w._make_vehicles(self.config.initial_vehicle_count)  # traffic + the ego, as highway-env does
        ego = w.controlled_vehicles[0]
        network = w.road.network
        self._destinations = {"ego": self.EGO_DESTINATION}
        self._through_junction: set[str] = set()
        pairs = [(ego, intersection_route(network, 0, self.EGO_DESTINATION))]
        for i in range(1, self.config.controlled_vehicles):
            origin = i % 4
            destination = int(w.np_random.choice([d for d in range(4) if d != origin]))
            lane = network.get_lane((f"o{origin}", f"ir{origin}", 0))
            s = 65.0 - 25.0 * (i // 4) + w.np_random.normal()  # [m] along the approach
            vehicle = Vehicle(w.road, lane.position(s, 0.0), heading=lane.heading_at(s), speed=lane.speed_limit)
            w.road.vehicles = [
                v
                for v in w.road.vehicles
                if v is ego or any(v is p[0] for p in pairs) or np.linalg.norm(v.position - vehicle.position) >= 15.0
            ]
            w.road.vehicles.append(vehicle)
            self._destinations[f"agent_{i}"] = destination
            pairs.append((vehicle, intersection_route(network, origin, destination)))
        return pairs

    def _has_succeeded(self, agent: str, vehicle: Vehicle) -> bool:
        d = self._destinations[agent]
        return (
            vehicle.lane_index[:2] == (f"il{d}", f"o{d}")
            and vehicle.lane.local_coordinates(vehicle.position)[0] >= EXIT_DISTANCE
        )

    def _has_exited_wrong(self, agent: str, vehicle: Vehicle) -> bool:
        # highway-env's has_arrived for any exit but the agent's own: 25 m into il<d> -> o<d>,
        # after passing through the junction (an ir<i> -> il<j> lane). Without that condition a
        # car that swerves from its approach into the neighbouring outgoing lane of the same
        # arm, already more than 25 m along it, would "exit" in 0.3 s.
        start, end = vehicle.lane_index[:2]
        if start.startswith("ir"):
            self._through_junction.add(agent)
        return (
            agent in self._through_junction
            and start.startswith("il")
            and end == f"o{start[2:]}"
            and end != f"o{self._destinations[agent]}"
            and vehicle.lane.local_coordinates(vehicle.position)[0] >= EXIT_DISTANCE
        )

    def _after_step(self) -> None:
        # As IntersectionEnv.step: drop vehicles that left, maybe spawn one.
        self.world._clear_vehicles()
        self.world._spawn_vehicle(spawn_probability=self.config.spawn_probability)
