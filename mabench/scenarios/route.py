"""Routes: the path an agent is asked to follow, as arc-length-parametrised polylines.

A route is built once per agent at reset from lane centrelines (highway-env lanes), and every
step gives the agent ``ROUTE_POINTS`` waypoints ``[x, y, heading, speed_limit]`` spaced
``ROUTE_SPACING`` metres apart, starting at the vehicle's projection on the route. 50 points at
1 m cover 49 m, more than a 3 s look-ahead at v_max = 15 m/s. ``speed_limit`` [m/s] is the
``speed_limit`` of the highway-env lane each stretch of the route was built from (10 m/s on
the intersection, 20 m/s on the merge road).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

ROUTE_POINTS = 50  #: K, waypoints per observation
ROUTE_SPACING = 1.0  #: [m] between consecutive waypoints
_DENSE = 0.25  #: [m] resolution of the stored polyline
_SEARCH = 40.0  #: [m] projection window ahead of/behind the last projection
DEFAULT_SPEED_LIMIT = 20.0  #: [m/s] highway-env's default lane speed limit, for pieces given none


def lane_points(lane, start: float = 0.0, end: float | None = None, step: float = _DENSE) -> np.ndarray:
    """Centreline points (n, 2) of a highway-env lane between two longitudinal coordinates [m]."""
    end = lane.length if end is None else end
    s = np.arange(start, end, step)
    return np.array([lane.position(si, 0.0) for si in s]).reshape(-1, 2)


class Route:
    """A polyline with arc length ``s`` [m], tangent headings [rad] and a goal arc length.

    :param points: (n, 2) world points [m], in driving order.
    :param goal_s: arc length [m] at which the task counts as done (for ``progress``);
        defaults to the end of the polyline.
    :param speed_limits: (n,) speed limit [m/s] of each point's lane (the limit holds from a
        point to the next); defaults to ``DEFAULT_SPEED_LIMIT`` everywhere.
    """

    def __init__(self, points: np.ndarray, goal_s: float | None = None, speed_limits: np.ndarray | None = None):
        pts = np.asarray(points, dtype=float)
        limits = (
            np.full(len(pts), DEFAULT_SPEED_LIMIT) if speed_limits is None else np.asarray(speed_limits, dtype=float)
        )
        if limits.shape != (len(pts),):
            raise ValueError(f"speed_limits: expected shape ({len(pts)},), got {limits.shape}")
        keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
        pts, limits = pts[keep], limits[keep]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        # Re-sample uniformly so projection and interpolation are cheap and even.
        self.s = np.arange(0.0, s[-1], _DENSE)
        self.xy = np.stack([np.interp(self.s, s, pts[:, 0]), np.interp(self.s, s, pts[:, 1])], axis=1)
        # Piecewise constant: each resampled point takes the limit of the input point at or before it.
        self.speed_limit = limits[np.clip(np.searchsorted(s, self.s, side="right") - 1, 0, len(limits) - 1)]
        d = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))  # unwrapped for interpolation
        self.length = float(self.s[-1])
        self.goal_s = float(self.length if goal_s is None else goal_s)
        self._last: int | None = None

    @classmethod
    def from_pieces(
        cls, pieces: Sequence[np.ndarray], goal_s: float | None = None, speed_limits: Sequence[float] | None = None
    ) -> Route:
        """A route through ``pieces`` (each (n_i, 2)) in order; ``speed_limits``: one [m/s] per piece."""
        if speed_limits is not None and len(speed_limits) != len(pieces):
            raise ValueError(f"speed_limits: expected one per piece ({len(pieces)}), got {len(speed_limits)}")
        limits = None
        if speed_limits is not None:
            limits = np.concatenate([np.full(len(p), float(v)) for p, v in zip(pieces, speed_limits)])
        return cls(np.concatenate([p for p in pieces if len(p)]).reshape(-1, 2), goal_s, limits)

    def reset_projection(self) -> None:
        """Forget the previous projection: the next one searches the whole route."""
        self._last = None

    def project(self, position: np.ndarray) -> tuple[float, float]:
        """Arc length [m] of the closest route point, and signed lateral offset [m] (> 0 on the +y side
        of the route: its right as highway-env draws it, y down).

        Searches a window around the previous projection, so a route that passes near itself
        (or another lane) does not make the projection jump.
        """
        w = int(_SEARCH / _DENSE)
        if self._last is None:
            lo, hi = 0, len(self.s)
        else:
            lo, hi = max(0, self._last - w // 4), min(len(self.s), self._last + w)
        d = self.xy[lo:hi] - position
        i = lo + int(np.argmin(np.einsum("ij,ij->i", d, d)))
        self._last = i
        h = self.heading[i]
        dx, dy = position - self.xy[i]
        lateral = -dx * np.sin(h) + dy * np.cos(h)
        return float(self.s[i]), float(lateral)

    def waypoints(self, s0: float, count: int = ROUTE_POINTS, spacing: float = ROUTE_SPACING) -> np.ndarray:
        """(count, 4) waypoints [x, y, heading, speed_limit] from arc length ``s0``; clamped at
        the route end."""
        s = np.minimum(s0 + spacing * np.arange(count), self.length)
        h = np.interp(s, self.s, self.heading)
        return np.stack(
            [np.interp(s, self.s, self.xy[:, 0]), np.interp(s, self.s, self.xy[:, 1]), wrap(h), self.limit_at(s)],
            axis=1,
        )

    def limit_at(self, s) -> np.ndarray:
        """Speed limit [m/s] at arc length(s) ``s`` [m]."""
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.s) - 1)
        return self.speed_limit[i]

    def heading_at(self, s: float) -> float:
        """Route heading [rad] at arc length ``s`` [m], wrapped to [-pi, pi)."""
        return float(wrap(np.interp(s, self.s, self.heading)))


def wrap(angle):
    """Wrap angles [rad] to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
