"""Simple reference agents: a sanity floor for the leaderboard and a tool for tests."""

from __future__ import annotations

import numpy as np

from mabench.agents.base import check_options
from mabench.errors import MabenchError
from mabench.scenarios.base import ACTION_HIGH, ACTION_LOW

L_WHEELBASE = 2.5  # [m] highway-env's kinematic Vehicle: LENGTH / 2


class LaneFollow:
    """Pure-pursuit route follower at a constant target speed; ignores other vehicles."""

    def __init__(self, speed: float = 10.0, lookahead: float = 6.0, gain: float = 1.0):
        self.speed, self.lookahead, self.gain = speed, lookahead, gain

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        x, y, heading, v = observation["state"]
        route = observation["route"]
        i = min(int(round(self.lookahead)), len(route) - 1)  # route points are 1 m apart
        dx, dy = route[i, 0] - x, route[i, 1] - y
        alpha = np.arctan2(dy, dx) - heading
        alpha = np.arctan2(np.sin(alpha), np.cos(alpha))
        dist = max(np.hypot(dx, dy), 1e-3)
        # Pure pursuit for the kinematic bicycle: tan(beta) = L_r / L tan(delta) = 0.5 tan(delta)
        curvature = 2.0 * np.sin(alpha) / dist
        beta = np.arctan(curvature * L_WHEELBASE)
        steering = np.arctan(2.0 * np.tan(np.clip(beta, -0.7, 0.7)))
        return np.clip([self.gain * (self.speed - v), steering], ACTION_LOW, ACTION_HIGH)


class Idle:
    """Brakes to a stop and stays there: every episode should end in timeout or collision."""

    def reset(self, agent_id: str, seed: int | None = None) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        v = observation["state"][3]
        return np.clip([-2.0 * v, 0.0], ACTION_LOW, ACTION_HIGH)


def make_lane_follow(observation_space, action_space, **options) -> LaneFollow:
    """Pure-pursuit route follower at constant speed, blind to traffic (baseline)."""
    options = check_options("lane_follow", options, {"speed": float, "lookahead": float, "gain": float})
    for key in ("speed", "gain"):
        if key in options and options[key] < 0:
            raise MabenchError(f"agent 'lane_follow': option {key!r} expects a value >= 0, got {options[key]!r}")
    if "lookahead" in options and not options["lookahead"] > 0:
        raise MabenchError(
            f"agent 'lane_follow': option 'lookahead' expects a distance > 0 m, got {options['lookahead']!r}"
        )
    return LaneFollow(**options)


def make_idle(observation_space, action_space, **options) -> Idle:
    """Stops and waits (baseline: times out unless hit)."""
    check_options("idle", options, {})
    return Idle()
