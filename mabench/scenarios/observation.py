"""The per-agent observation (README, "Observation"): one ``Dict`` for learned and model-based agents.

Fields (SI units, global frame unless normalised):

============== ============ ==========================================================
``features``   (86,) f32    the paper's vector (Section III-B.1), normalised to ~[-1, 1]
``state``      (4,) f64     own [x, y, heading, speed]           [m, m, rad, m/s]
``neighbours`` (9, 6) f64   9 nearest others' [presence, x, y, vx, vy, heading] (heading not wrapped)
``route``      (50, 4) f64  waypoints [x, y, heading, speed_limit], 1 m apart, from the
                            own projection          [m, m, rad, m/s]
``navigation`` (10,) f32    the route seen from the agent itself, normalised (below)
============== ============ ==========================================================

``navigation`` layout (``NAVIGATION_NAMES``), each clipped to [-1, 1]: lateral offset from
the route / 4 m (> 0 on the +y side), heading error (own heading - route heading) / pi, then the
route points 5, 10 and 20 m ahead (arc length) in the agent's own frame (x forward, y = +90 degrees
from the heading: left in highway-env's right-handed x-y coordinates, which it draws with y down,
so the right as drawn; the ego's left turn at the intersection reads y < 0), each
divided by its look-ahead distance (so a straight route dead ahead reads (1, 0)), then the
speed limit 20 m ahead / 30 m/s, then the agent's own speed / 40 m/s (highway-env's top vehicle
speed; in ``features`` the speed saturates at 22.5 m/s, v / v_max at 1.5, vx and vy at 20 m/s,
where the reward stops paying for speed). Computed from the same route the ``route`` field holds.
Layout v2 had the first nine values only (``NAVIGATION_V2_DIM``; a checkpoint trained on it reads
them, :mod:`mabench.agents.checkpoint`).

``features`` layout: 10 vehicle rows (this agent first, then the 9 nearest) x
``[presence, x/100, y/100, vx/20, vy/20, heading/pi, sin h, cos h]`` (80 values), then six
context values: ``v/v_max`` (clipped to [-1, 1.5]), route progress in [0, 1],
nearest-vehicle distance / 30 m (1 if none, clipped to 1), arc length to the nearest predicted
conflict / 45 m (1 if none; 45 m = 3 s at v_max), visible vehicles / 9, fraction of episode
time remaining. Positions and speeds saturate at +-1 (global coordinates, as in the paper: on
the merge road x reaches 460 m, one reason transfer is hard).

Perception noise (scenario option ``observation_noise=sigma``, :func:`add_noise`): Gaussian
noise of standard deviation sigma in the normalised units of ``features``, added to what every
agent sees, drawn from a generator seeded with the episode's seed (the traffic is unchanged):
``features`` every value but the ten presence flags, + N(0, sigma), clipped to the field's
bounds; ``navigation`` + N(0, sigma), clipped to [-1, 1] (its own speed is the noisy ``state``
speed / 40 m/s, one measurement); ``state`` and the present rows of
``neighbours`` in physical units at the features' scales: positions + N(0, 100 sigma) m,
velocities and speed + N(0, 20 sigma) m/s (speed floored at 0), headings + N(0, pi sigma) rad.
``route`` is map knowledge and stays exact. The published code's experiment added the noise
to the policy's normalised input only, and its Pure MPC read the simulator's true state; here
every agent reads the observation, so the noise reaches the MPC too.
"""

from __future__ import annotations

from typing import cast

import numpy as np
from gymnasium import spaces

from mabench.scenarios.route import ROUTE_POINTS, wrap

N_NEIGHBOURS = 9  #: other vehicles observed
PER_VEHICLE = 8  #: features per vehicle row
N_CONTEXT = 6
FEATURES_DIM = (N_NEIGHBOURS + 1) * PER_VEHICLE + N_CONTEXT  #: 86
POSITION_RANGE = 100.0  #: [m] x, y normalisation (published ranges)
VELOCITY_RANGE = 20.0  #: [m/s] vx, vy normalisation
NEAREST_RANGE = 30.0  #: [m] nearest-vehicle distance normalisation (also the reward's d)
CONFLICT_RANGE = 45.0  #: [m] conflict distance normalisation: 3 s at v_max = 15 m/s

LATERAL_RANGE = 4.0  #: [m] lateral offset normalisation (one lane width)
LOOKAHEAD = (5.0, 10.0, 20.0)  #: [m] route points in ``navigation``
SPEED_LIMIT_RANGE = 30.0  #: [m/s] speed-limit normalisation (the MPC's speed bound)
SPEED_RANGE = 40.0  #: [m/s] own-speed normalisation in ``navigation`` (highway-env's ``Vehicle.MAX_SPEED``)
NAVIGATION_NAMES = (
    "lateral",
    "heading_error",
    "ahead5_x",
    "ahead5_y",
    "ahead10_x",
    "ahead10_y",
    "ahead20_x",
    "ahead20_y",
    "speed_limit_ahead",
    "speed",
)
NAVIGATION_DIM = len(NAVIGATION_NAMES)  #: 10
NAVIGATION_V2_DIM = 9  #: observation contract v2's ``navigation``: the first nine values, without ``speed``


_PRESENCE = np.arange(N_NEIGHBOURS + 1) * PER_VEHICLE  # presence flags in ``features``


def add_noise(
    obs: dict[str, np.ndarray], sigma: float, rng: np.random.Generator, space: spaces.Dict
) -> dict[str, np.ndarray]:
    """``obs`` with perception noise of ``sigma`` (normalised units; the module doc says per field)."""
    f = obs["features"].astype(np.float64)
    keep = f[_PRESENCE].copy()
    f += rng.normal(0.0, sigma, f.shape)
    f[_PRESENCE] = keep
    fs = cast(spaces.Box, space["features"])
    nav = obs["navigation"].astype(np.float64)
    nav[:NAVIGATION_V2_DIM] += rng.normal(0.0, sigma, NAVIGATION_V2_DIM)
    state = obs["state"] + rng.normal(0.0, sigma, 4) * (POSITION_RANGE, POSITION_RANGE, np.pi, VELOCITY_RANGE)
    state[3] = max(state[3], 0.0)
    nb = obs["neighbours"].copy()
    present = nb[:, 0] > 0
    scale = np.array([POSITION_RANGE, POSITION_RANGE, VELOCITY_RANGE, VELOCITY_RANGE, np.pi])
    nb[present, 1:] += rng.normal(0.0, sigma, (int(present.sum()), 5)) * scale
    # the own speed in ``navigation`` is the noisy ``state`` speed: one measurement, and no extra
    # draw (every value of contract v2 gets the noise it got before ``speed`` was added)
    nav[NAVIGATION_V2_DIM] = state[3] / SPEED_RANGE
    nav = np.clip(nav, -1.0, 1.0)
    return {
        **obs,
        "features": np.clip(f, fs.low, fs.high).astype(np.float32),
        "navigation": nav.astype(np.float32),
        "state": state,
        "neighbours": nb,
    }


def observation_space() -> spaces.Dict:
    """A fresh observation space (scenarios cache one per agent)."""
    f_low = -np.ones(FEATURES_DIM, dtype=np.float32)
    f_high = np.ones(FEATURES_DIM, dtype=np.float32)
    f_high[80] = 1.5  # v / v_max may exceed 1 (merge starts at 20 m/s)
    f_low[81:] = 0.0  # progress, distances, counts, time are in [0, 1]
    return spaces.Dict(
        {
            "features": spaces.Box(f_low, f_high, dtype=np.float32),
            "state": spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64),
            "neighbours": spaces.Box(-np.inf, np.inf, shape=(N_NEIGHBOURS, 6), dtype=np.float64),
            "route": spaces.Box(-np.inf, np.inf, shape=(ROUTE_POINTS, 4), dtype=np.float64),
            "navigation": spaces.Box(-1.0, 1.0, shape=(NAVIGATION_DIM,), dtype=np.float32),
        }
    )


def navigation(
    position: np.ndarray,
    heading: float,
    lateral: float,
    route_heading: float,
    ahead: np.ndarray,
    limit_ahead: float,
    speed: float,
) -> np.ndarray:
    """The (10,) ``navigation`` vector (layout in the module doc).

    :param position: own (2,) [m]; :param heading: own heading [rad]
    :param lateral: signed offset from the route [m], > 0 on its +y side (the right as drawn, y down)
    :param route_heading: route heading at the own projection [rad]
    :param ahead: (3, 2) route points ``LOOKAHEAD`` metres ahead, global frame [m]
    :param limit_ahead: speed limit at the last look-ahead point [m/s]
    :param speed: own speed [m/s]
    """
    c, s = np.cos(heading), np.sin(heading)
    d = np.asarray(ahead, dtype=float) - np.asarray(position, dtype=float)[:2]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1) / np.asarray(LOOKAHEAD)[:, None]
    out = np.concatenate(
        [
            [lateral / LATERAL_RANGE, float(wrap(heading - route_heading)) / np.pi],
            local.ravel(),
            [limit_ahead / SPEED_LIMIT_RANGE, speed / SPEED_RANGE],
        ]
    )
    return np.clip(out, -1.0, 1.0).astype(np.float32)


def vehicle_rows(own: np.ndarray, neighbours: np.ndarray) -> np.ndarray:
    """(10, 8) normalised rows from own [x, y, vx, vy, heading] and (9, 6) neighbours."""
    raw = np.zeros((N_NEIGHBOURS + 1, 6))
    raw[0, 0] = 1.0
    raw[0, 1:] = own
    raw[1:] = neighbours
    h = wrap(raw[:, 5])
    rows = np.stack(
        [
            raw[:, 0],
            raw[:, 1] / POSITION_RANGE,
            raw[:, 2] / POSITION_RANGE,
            raw[:, 3] / VELOCITY_RANGE,
            raw[:, 4] / VELOCITY_RANGE,
            h / np.pi,
            np.sin(h),
            np.cos(h),
        ],
        axis=1,
    )
    rows[raw[:, 0] == 0] = 0.0  # absent vehicles are all zeros, including cos h
    return np.clip(rows, -1.0, 1.0)


def features(
    own: np.ndarray,
    neighbours: np.ndarray,
    speed: float,
    progress: float,
    nearest: float,
    conflict: float,
    time_remaining: float,
    v_max: float,
) -> np.ndarray:
    """The 86-dim feature vector.

    :param own: own [x, y, vx, vy, heading] [m, m, m/s, m/s, rad]
    :param neighbours: (9, 6) [presence, x, y, vx, vy, heading]
    :param speed: own speed [m/s]
    :param progress: route progress in [0, 1]
    :param nearest: distance to the nearest other vehicle [m] (inf if none)
    :param conflict: arc length to the nearest predicted conflict [m] (inf if none)
    :param time_remaining: fraction of the episode left, in [0, 1]
    :param v_max: [m/s]
    """
    context = np.array(
        [
            np.clip(speed / v_max, -1.0, 1.5),
            np.clip(progress, 0.0, 1.0),
            min(nearest / NEAREST_RANGE, 1.0),
            min(conflict / CONFLICT_RANGE, 1.0),
            neighbours[:, 0].sum() / N_NEIGHBOURS,
            np.clip(time_remaining, 0.0, 1.0),
        ]
    )
    return np.concatenate([vehicle_rows(own, neighbours).ravel(), context]).astype(np.float32)


def nearest_neighbours(position: np.ndarray, others: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
    """The 9 nearest others within ``radius``, as (9, 6) rows, and the nearest distance [m].

    :param others: (M, 5) [x, y, vx, vy, heading] of every other vehicle.
    """
    rows = np.zeros((N_NEIGHBOURS, 6))
    if len(others) == 0:
        return rows, np.inf
    d = np.hypot(others[:, 0] - position[0], others[:, 1] - position[1])
    order = np.argsort(d, kind="stable")
    order = order[d[order] < radius][:N_NEIGHBOURS]
    rows[: len(order), 0] = 1.0
    rows[: len(order), 1:] = others[order]
    return rows, float(d[order[0]]) if len(order) else np.inf
