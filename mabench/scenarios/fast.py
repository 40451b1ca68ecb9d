"""Fast simulation: drop-in subclasses of highway-env's road, network and IDM classes.

Scenarios use these when ``config.fast`` is true (the default); ``fast=False`` runs the
unmodified highway-env classes (the *reference mode*). highway-env stays an unmodified
dependency: nothing here patches its classes, a fast world only gives *its own* road and
network these classes (see :func:`make_fast`).

Every override computes exactly what the method it replaces computes, with the same
floating-point operations where a value is kept, so the traffic is the same, vehicle for
vehicle, to the last bit (``tests/test_fast_equivalence.py`` checks it at 1e-9 against the
reference mode). Where numpy vectorisation would change rounding, it is used only as a
conservative *filter*: a pair, lane or vehicle is skipped only when an approximate value is
farther than ``SLACK`` beyond the threshold that decides it, so the skipped work could not
have changed anything; whatever is left runs the original highway-env code.

============================================ ==================================================
replaces (highway-env 1.12.1)                 why it was slow / what the override does
============================================ ==================================================
``RoadNetwork.get_closest_lane_index``        full scan of every lane (20 at the intersection)
                                              on every vehicle update, 3 per control step:
                                              branch and bound on cached per-cell lower bounds
``RegulatedRoad.enforce_road_rules`` /        re-predicts both vehicles for every pair, the
``is_conflict_possible``                      kinematic ego by deep-copying it *and the whole
                                              road*: one prediction per vehicle (floats, no
                                              copy), one numpy distance pre-check for all pairs
``ControlledVehicle.``                        one route walk per time: all times at once
``predict_trajectory_constant_speed``
``Road.step`` (collisions)                    ``handle_collisions`` on every pair: pairs farther
                                              apart than their bounding radii plus the distance
                                              moved are skipped (``_is_colliding``'s pre-check)
``Road.neighbour_vehicles``                   lane coordinates of every vehicle, for every IDM
                                              vehicle, every sub-step: numpy on-lane filter and
                                              per-lane lists memoised while vehicles decide
``IDMVehicle.act`` / ``acceleration``,        ``np.clip`` on single floats (microseconds each),
``ControlledVehicle.steering_control`` /      repeated lane coordinates: comparisons, memo
                                              (seeded with the coordinates the closest-lane
                                              search of the last update computed);
``follow_road``, ``lane_distance_to``,        two-element arrays for one position update:
``IDMVehicle.step``                           the same operations on floats
============================================ ==================================================

Upgrading highway-env: these copies were checked against the sources of the versions in
:data:`TESTED_HIGHWAY_ENV` only (``pyproject.toml`` allows ``>=1.12.1,<1.13``; CI installs
the exact pin of ``.ci/constraints.txt``). On any other installed version, a warning
(``RuntimeWarning``, once per process: the first scenario made without ``fast``, or the first
fast road built) says so, and the scenarios' ``fast`` option defaults to False (see
:func:`fast_default`); an explicit ``fast=True`` still selects these classes.
``tests/test_fast_upstream.py`` records a hash of the source of every highway-env method
copied, re-implemented or relied on here and fails, naming the method, when one changes: re-check
the copy here against it, then update the hash and add the version to ``TESTED_HIGHWAY_ENV``.

Where a step's time goes in both modes (a cProfile of ``intersection-hard``) is in
docs/decisions.md ("Measurements behind code defaults"): in the reference mode ``enforce_road_rules`` (the ego's deep-copy
prediction) and ``get_closest_lane_index`` dominate.
"""

from __future__ import annotations

import functools
import importlib.metadata
import math
import warnings
from typing import TYPE_CHECKING

import numpy as np
from highway_env import utils
from highway_env.road.lane import AbstractLane, CircularLane, SineLane, StraightLane
from highway_env.road.regulation import RegulatedRoad
from highway_env.road.road import LaneIndex, Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle
from highway_env.vehicle.kinematics import Vehicle
from highway_env.vehicle.objects import Landmark

if TYPE_CHECKING:  # for the type checker, the mixins below extend the classes they are mixed into
    from highway_env.envs.common.abstract import AbstractEnv as _WorldBase
    from highway_env.vehicle.behavior import IDMVehicle as _IDMBase
else:
    _IDMBase = _WorldBase = object

#: highway-env versions whose sources the overrides below were checked against (see the module
#: docstring, "Upgrading highway-env").
TESTED_HIGHWAY_ENV = ("1.12.1",)

_tested: bool | None = None  # whether the installed highway-env is tested; None: not looked up yet


def installed_highway_env_version() -> str | None:
    """The installed highway-env distribution's version, None without package metadata."""
    try:
        return importlib.metadata.version("highway-env")
    except importlib.metadata.PackageNotFoundError:
        return None


def highway_env_tested() -> bool:
    """Whether the installed highway-env is one of :data:`TESTED_HIGHWAY_ENV`. Looked up once
    per process; the first time it is not, a ``RuntimeWarning`` says so (once)."""
    global _tested
    if _tested is None:
        version = installed_highway_env_version()
        _tested = version in TESTED_HIGHWAY_ENV
        if not _tested:
            installed = (
                f"highway-env {version} is installed"
                if version
                else "highway-env is installed without package metadata (version unknown)"
            )
            warnings.warn(
                f"{installed}, but mabench.scenarios.fast was checked only against highway-env "
                f"{', '.join(TESTED_HIGHWAY_ENV)}: the scenarios' `fast` option now defaults to False "
                "(the unmodified highway-env classes). Pass fast=True to use the fast simulation anyway; "
                "tests/test_fast_upstream.py and tests/test_fast_equivalence.py check it.",
                RuntimeWarning,
                stacklevel=2,
            )
    return _tested


def fast_default() -> bool:
    """Default of the scenarios' ``fast`` option: True on a tested highway-env (see
    :data:`TESTED_HIGHWAY_ENV`), else False (with the warning of :func:`highway_env_tested`)."""
    return highway_env_tested()


#: [m] (or [m + rad]) margin by which an approximate value must clear a threshold before
#: work is skipped. Far above the rounding error of the numpy filters (~1e-12 for the
#: coordinates of these roads) and far below any distance that matters.
SLACK = 1e-6


# --- closest lane ---------------------------------------------------------------------------------
CELL = 1.0  #: [m] side of the grid cells that cache each lane's distance lower bound (1 m: half the
#: distance evaluations of 4 m cells on the merge, whose parallel lanes are 4 m apart)
_CELL_CACHE: dict[tuple, dict] = {}  # lane geometry -> {(i, j): cell}, shared by equal networks


class FastRoadNetwork(RoadNetwork):
    """``RoadNetwork`` whose closest-lane search skips lanes that cannot be the closest."""

    _lanes: tuple | None = None  # (indexes, lanes, boxes, margins, straight-lane headings)
    _cells: dict | None = None  # (i, j) -> [(lower bound, k, lane heading or None), ...]
    _filter: tuple | None = None  # on-lane filter arrays, see maybe_on_lanes
    _coords: dict | None = None  # id(position) -> (x, y, {id(lane): (s, r)}), see known_coordinates

    def __getstate__(self) -> dict:
        """Pickled without the lookup tables, which are rebuilt on first use (and then share
        the process's cell cache again)."""
        state = self.__dict__.copy()
        for name in ("_lanes", "_cells", "_filter", "_coords"):
            state.pop(name, None)
        return state

    def add_lane(self, _from: str, _to: str, lane) -> None:
        """As ``RoadNetwork.add_lane``; also forgets the cached lane tables."""
        super().add_lane(_from, _to, lane)
        self._lanes = self._cells = self._filter = None

    def _lane_table(self) -> tuple:
        if self._lanes is None:
            indexes, lanes, boxes, margins, headings = [], [], [], [], []
            for _from, to_dict in self.graph.items():
                for _to, lane_list in to_dict.items():
                    for _id, lane in enumerate(lane_list):
                        box, margin = _centreline_box(lane)
                        indexes.append((_from, _to, _id))
                        lanes.append(lane)
                        boxes.append(box)
                        margins.append(margin)
                        headings.append(float(lane.heading) if type(lane) is StraightLane else None)
            self._lanes = (indexes, lanes, np.array(boxes, dtype=float).reshape(-1, 4), np.array(margins), headings)
            # Cells depend on nothing else, and scenarios rebuild the same road every episode.
            key = tuple(zip(indexes, map(tuple, boxes), margins, headings))
            if key not in _CELL_CACHE and len(_CELL_CACHE) >= 16:
                _CELL_CACHE.pop(next(iter(_CELL_CACHE)))
            self._cells = _CELL_CACHE.setdefault(key, {})
        return self._lanes

    def _cell(self, i: int, j: int) -> list:
        """Lanes sorted by a lower bound of their distance from any point of cell (i, j)."""
        assert self._cells is not None and self._lanes is not None  # built by _lane_table
        cell = self._cells.get((i, j))
        if cell is None:
            _, _, box, margin, headings = self._lanes
            x0, y0 = i * CELL, j * CELL
            gx = np.maximum(np.maximum(box[:, 0] - (x0 + CELL), x0 - box[:, 2]), 0.0)
            gy = np.maximum(np.maximum(box[:, 1] - (y0 + CELL), y0 - box[:, 3]), 0.0)
            lb = np.sqrt(gx * gx + gy * gy) - margin
            order = np.argsort(lb, kind="stable").tolist()
            lb = lb.tolist()
            cell = self._cells[(i, j)] = [(lb[k], k, headings[k]) for k in order]
        return cell

    def get_closest_lane_index(self, position: np.ndarray, heading: float | None = None) -> LaneIndex:
        """Replaces ``RoadNetwork.get_closest_lane_index`` (a full scan of every lane).

        Same result, proven: every lane has a lower bound on its ``distance_with_heading``
        from any point of a ``CELL``-sized grid cell (the distance between the cell and a box
        around the lane's centreline, minus a sine lane's amplitude; see
        :func:`_centreline_box`), plus, for straight lanes, the heading term, which is exact.
        Lanes are evaluated with the original method in increasing bound order, until the
        bound exceeds the best exact distance found by more than ``SLACK``: no skipped lane
        can reach the minimum. Among the evaluated lanes, the first in graph order with the
        minimum distance wins, as ``np.argmin`` over the full scan does. A non-finite
        position or distance falls back to the full scan.
        """
        indexes, lanes, _, _, _ = self._lane_table()
        x, y = float(position[0]), float(position[1])
        if not (math.isfinite(x) and math.isfinite(y)):
            return super().get_closest_lane_index(position, heading)
        best, best_k = math.inf, -1
        coords = {}
        for lb, k, lane_heading in self._cell(math.floor(x / CELL), math.floor(y / CELL)):
            if lb > best + SLACK:
                break
            if lane_heading is not None and heading is not None:
                if lb + abs(utils.wrap_to_pi(heading - lane_heading)) > best + SLACK:
                    continue
            lane = lanes[k]
            if _plain_distance(type(lane)):  # type: ignore[arg-type]  # mypy#11470: type[Any] is not seen as Hashable
                # AbstractLane.distance_with_heading (heading_weight 1) / .distance, verbatim,
                # keeping the lane coordinates it computes (known_coordinates).
                s_l, r_l = coords[id(lane)] = lane.local_coordinates(position)
                d = abs(r_l) + max(s_l - lane.length, 0) + max(0 - s_l, 0)
                if heading is not None:
                    d = d + 1.0 * np.abs(lane.local_angle(heading, s_l))
            else:
                d = lane.distance_with_heading(position, heading)
            if d != d:  # NaN: np.argmin's NaN rule, leave it to the full scan
                return super().get_closest_lane_index(position, heading)
            if d < best or (d == best and k < best_k):
                best, best_k = d, k
        if best_k < 0:
            return super().get_closest_lane_index(position, heading)
        memo = self._coords
        if memo is None or len(memo) > 4096:  # bounded: ids of temporaries are reused anyway
            memo = self._coords = {}
        memo[id(position)] = (x, y, coords)
        return indexes[best_k]

    def known_coordinates(self, lane, position) -> tuple[float, float] | None:
        """``lane.local_coordinates(position)`` if the last closest-lane search at this very
        position (same array, same values) computed it, else None. Lanes do not change, so
        it is the same pair that a new call would return. This is what the IDM asks next:
        a vehicle's update ends in a closest-lane search at its new position, and its next
        decision starts from its coordinates on that lane."""
        memo = self._coords
        if memo is None:
            return None
        entry = memo.get(id(position))
        if entry is None or entry[0] != position[0] or entry[1] != position[1]:
            return None
        return entry[2].get(id(lane))

    def maybe_on_lanes(self, pos: np.ndarray, margin: float) -> tuple[dict, np.ndarray]:
        """For every lane and position, whether ``lane.on_lane(position, margin=margin)`` may
        hold (``False`` only if it certainly fails; approximate lane coordinates must miss
        the bounds by more than ``SLACK``). Returns ``{id(lane): row}`` and the
        ``(lanes, positions)`` mask.

        ``on_lane``: ``|lateral| <= width / 2 + margin`` and
        ``-VEHICLE_LENGTH <= longitudinal < length + VEHICLE_LENGTH``; for a circular lane
        ``|lateral| = | |position - centre| - radius |``; other lanes always may.
        """
        if self._filter is None:
            _, lanes, _, _, _ = self._lane_table()
            rows = {id(lane): k for k, lane in enumerate(lanes)}
            straight = [k for k, lane in enumerate(lanes) if type(lane) is StraightLane]
            circular = [k for k, lane in enumerate(lanes) if type(lane) is CircularLane]
            s_lanes, c_lanes = [lanes[k] for k in straight], [lanes[k] for k in circular]
            # Straight lanes: [longitudinal | lateral] = position @ axes - offset, one product
            # (the subtraction loses ~1e-13 m at these coordinates, far below SLACK).
            axes = (
                np.array(
                    [lane.direction for lane in s_lanes] + [lane.direction_lateral for lane in s_lanes], dtype=float
                )
                .reshape(-1, 2)
                .T
            )  # (2, 2S)
            starts = np.array([lane.start for lane in s_lanes] * 2, dtype=float).reshape(-1, 2)
            offset = np.einsum("ij,ji->i", starts, axes)  # (2S,) start . axis
            lo = np.array([-lane.VEHICLE_LENGTH for lane in s_lanes], dtype=float) - SLACK
            hi = np.array([lane.length + lane.VEHICLE_LENGTH for lane in s_lanes], dtype=float) + SLACK
            half_s = np.array([lane.width / 2 for lane in s_lanes], dtype=float)
            centre = np.array([lane.center for lane in c_lanes], dtype=float).reshape(-1, 2)
            radius = np.array([lane.radius for lane in c_lanes], dtype=float)
            half_c = np.array([lane.width / 2 for lane in c_lanes], dtype=float)
            self._filter = (
                rows,
                len(lanes),
                np.array(straight, dtype=int),
                axes,
                offset,
                lo,
                hi,
                half_s,
                np.array(circular, dtype=int),
                centre,
                radius,
                half_c,
            )
        rows, n_lanes, straight, axes, offset, lo, hi, half_s, circular, centre, radius, half_c = self._filter
        ok = np.ones((n_lanes, len(pos)), dtype=bool)  # other lane types: always may
        reach = margin + SLACK
        if len(straight):
            n = len(straight)
            coords = pos @ axes - offset  # (M, 2S): longitudinal, then lateral, per lane
            lon = coords[:, :n]
            ok[straight] = ((np.abs(coords[:, n:]) <= half_s + reach) & (lon >= lo) & (lon <= hi)).T
        if len(circular):
            d = pos[None, :, :] - centre[:, None, :]  # (C, M, 2)
            rho = np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
            ok[circular] = np.abs(rho - radius[:, None]) <= (half_c + reach)[:, None]
        return rows, ok


@functools.cache
def _plain_distance(lane_type: type[AbstractLane]) -> bool:
    """Whether ``lane_type`` keeps ``AbstractLane.distance_with_heading`` and ``.distance``
    (then :meth:`FastRoadNetwork.get_closest_lane_index` evaluates them inline)."""
    return (
        lane_type.distance_with_heading is AbstractLane.distance_with_heading
        and lane_type.distance is AbstractLane.distance
    )


def _centreline_box(lane) -> tuple[list[float], float]:
    """Axis-aligned box containing a lane's centreline, and a margin to subtract from the
    distance to it, such that ``distance_with_heading >= dist(position, box) - margin``.

    - straight lane: ``|r| + overshoot >= ||(r, overshoot)|| = distance to the segment``;
    - circular lane: ``|r| + R |dphi|`` is the length of a path (radially to the circle,
      then along it) to a point of the arc; the box of 65 samples is padded by the sagitta
      between samples;
    - sine lane: ``r`` is measured from the sine curve, which is within ``|amplitude|`` of
      the straight base line: box of the base line, margin ``|amplitude|``;
    - any other lane: no bound (an infinite box), always evaluated.
    """
    if type(lane) is StraightLane:
        pts = np.array([lane.start, lane.end], dtype=float)
        return [*pts.min(axis=0), *pts.max(axis=0)], 0.0
    if type(lane) is SineLane:
        pts = np.array([lane.start, lane.end], dtype=float)
        return [*pts.min(axis=0), *pts.max(axis=0)], abs(float(lane.amplitude)) + SLACK
    if type(lane) is CircularLane:
        n = 64
        pts = np.array([lane.position(s, 0.0) for s in np.linspace(0.0, lane.length, n + 1)])
        dphi = abs(lane.length / lane.radius) / n
        pad = lane.radius * (1.0 - math.cos(dphi / 2)) + SLACK
        return [*(pts.min(axis=0) - pad), *(pts.max(axis=0) + pad)], 0.0
    return [-math.inf, -math.inf, math.inf, math.inf], 0.0


# --- road: collisions, neighbours ------------------------------------------------------------------
class FastRoad(Road):
    """``Road`` with broad-phase collision culling and a filtered neighbour search."""

    _act_cache: dict | None = None  # memo of lane queries, valid while vehicles decide

    def act(self) -> None:
        """As ``Road.act``. Nothing moves while vehicles decide, so lane coordinates and
        on-lane lists are memoised meanwhile (see :func:`local_coordinates`)."""
        self._act_cache = {}
        try:
            for vehicle in self.vehicles:
                vehicle.act()
        finally:
            self._act_cache = None

    def step(self, dt: float) -> None:
        """Replaces ``Road.step``: the same vehicle updates and ``handle_collisions`` calls,
        in the same order, minus the pairs ``RoadObject._is_colliding`` would dismiss at its
        spherical pre-check (centre distance > mean diagonal + ``speed * dt``): those calls
        have no effect."""
        vehicles, objects = self.vehicles, self.objects
        for vehicle in vehicles:
            vehicle.step(dt)
        n = len(vehicles)
        if n == 0:
            return
        everything = vehicles + objects
        pos = _positions(everything)
        radius = np.array([o.diagonal for o in everything]) / 2
        reach = radius[:n] + np.array([v.speed for v in vehicles]) * dt + SLACK  # (n,)
        diff = pos[None, :, :] - pos[:n, None, :]
        dist = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2)  # (n, n + m)
        near = dist <= reach[:, None] + radius[None, :]
        near[:, :n] &= _upper(n)  # vehicle pairs i < j
        for i, j in zip(*np.nonzero(near)):
            vehicles[i].handle_collisions(everything[j], dt)

    def _on_lane(self, lane) -> list[tuple]:
        """``(object, s)`` for the objects of ``vehicles + objects`` (in that order) that
        pass ``lane.on_lane(.., margin=1)``, ``s`` their longitudinal lane coordinate."""
        cache = self._act_cache
        if cache is not None and ("on", id(lane)) in cache:
            return cache[("on", id(lane))]
        everything = self.vehicles + self.objects
        filtered = cache.get("filter") if cache is not None else None
        if filtered is None:
            filtered = self.network.maybe_on_lanes(_positions(everything), margin=1.0)
            if cache is not None:
                cache["filter"] = filtered
        rows, ok = filtered
        row = rows.get(id(lane))
        candidates = ok[row].nonzero()[0].tolist() if row is not None else range(len(everything))
        out = []
        for k in candidates:
            v = everything[k]
            if isinstance(v, Landmark):
                continue
            s_v, lat_v = local_coordinates(self, lane, v)
            if lane.on_lane(v.position, s_v, lat_v, margin=1):
                out.append((v, s_v))
        if cache is not None:
            cache[("on", id(lane))] = out
        return out

    def neighbour_vehicles(self, vehicle, lane_index: LaneIndex = None):
        """Replaces ``Road.neighbour_vehicles``: the same scan and comparisons, but over the
        objects on the lane only (pre-filtered in numpy by ``maybe_on_lanes``, then the
        original ``on_lane`` test; memoised per lane during :meth:`act`); the others fail
        ``on_lane`` and are skipped by the original too. The connected-lanes variant and a
        network other than :class:`FastRoadNetwork` run the original."""
        if self.neighbour_vehicles_connected_lanes or not isinstance(self.network, FastRoadNetwork):
            return super().neighbour_vehicles(vehicle, lane_index)
        lane_index = lane_index or vehicle.lane_index
        if not lane_index:
            return None, None
        lane = self.network.get_lane(lane_index)
        s = local_coordinates(self, lane, vehicle)[0]
        s_front = s_rear = None
        v_front = v_rear = None
        for v, s_v in self._on_lane(lane):
            if v is vehicle:
                continue
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front = s_v
                v_front = v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear = s_v
                v_rear = v
        return v_front, v_rear


_UPPER: dict[int, np.ndarray] = {}


def _upper(n: int) -> np.ndarray:
    """``np.triu(np.ones((n, n), dtype=bool), 1)``, made once per size (read-only)."""
    mask = _UPPER.get(n)
    if mask is None:
        mask = _UPPER[n] = np.triu(np.ones((n, n), dtype=bool), 1)
        mask.flags.writeable = False
    return mask


def local_coordinates(road, lane, obj) -> tuple[float, float]:
    """``lane.local_coordinates(obj.position)``, memoised while a :class:`FastRoad` acts
    (positions do not change then, so the memo returns the very same numbers)."""
    cache = getattr(road, "_act_cache", None)
    if cache is None:
        return lane.local_coordinates(obj.position)
    key = (id(lane), id(obj))
    value = cache.get(key)
    if value is None:
        network = road.network
        if type(network) is FastRoadNetwork:
            value = network.known_coordinates(lane, obj.position)
        if value is None:
            value = lane.local_coordinates(obj.position)
        cache[key] = value
    return value


def _positions(objects) -> np.ndarray:
    return np.array([o.position for o in objects], dtype=float).reshape(-1, 2)


# --- regulation (intersection priorities) ------------------------------------------------------------
class FastRegulatedRoad(RegulatedRoad, FastRoad):
    """``RegulatedRoad`` (intersection priorities) on a :class:`FastRoad`."""

    def enforce_road_rules(self) -> None:
        """Replaces ``RegulatedRoad.enforce_road_rules``.

        The original calls ``is_conflict_possible`` on every pair, which predicts *both*
        vehicles again for every pair, the kinematic ego by ``copy.deepcopy`` (of the vehicle,
        its road and every vehicle on it) and 11 ``step`` calls. Here each vehicle is predicted
        once (predictions do not depend on the pair nor on the yielding state set in the
        loop), pairs that stay farther apart than the spherical pre-check's ``v1.LENGTH`` at
        every time are dismissed in one numpy pass, and the rest run the original per-time
        checks on the same positions and headings. Yielding is then resolved in the same
        pair order.
        """
        vehicles = self.vehicles
        for v in vehicles:  # unfreeze previous yielding vehicles (unchanged)
            if getattr(v, "is_yielding", False):
                if v.yield_timer >= self.YIELD_DURATION * self.REGULATION_FREQUENCY:
                    v.target_speed = v.lane.speed_limit
                    delattr(v, "color")
                    v.is_yielding = False
                else:
                    v.yield_timer += 1
        n = len(vehicles)
        if n < 2:
            return
        times = np.arange(0.25, 3, 0.25)  # is_conflict_possible's defaults (step, horizon)
        predictions = [predict_constant_speed(v, times) for v in vehicles]
        pos = np.array([p for p, _ in predictions], dtype=float)  # (n, T, 2)
        length = np.array([v.LENGTH for v in vehicles])
        diff = pos[None, :, :, :] - pos[:, None, :, :]
        close = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2) <= length[:, None, None] + SLACK
        candidates = close.any(axis=2) & _upper(n)
        for i, j in zip(*np.nonzero(candidates)):
            v1, v2 = vehicles[i], vehicles[j]
            if _conflict(v1, v2, predictions[i], predictions[j], close[i, j]):
                yielding_vehicle = self.respect_priorities(v1, v2)
                if (
                    yielding_vehicle is not None
                    and isinstance(yielding_vehicle, ControlledVehicle)
                    and not isinstance(yielding_vehicle, MDPVehicle)
                ):
                    yielding_vehicle.color = self.YIELDING_COLOR
                    yielding_vehicle.target_speed = 0
                    yielding_vehicle.is_yielding = True
                    yielding_vehicle.yield_timer = 0


def _conflict(v1, v2, prediction_1, prediction_2, close) -> bool:
    """The per-time loop of ``RegulatedRoad.is_conflict_possible``, on given predictions,
    minus the times ``close`` rules out (centres certainly farther apart than ``v1.LENGTH``:
    the loop's ``continue``)."""
    rows = zip(*prediction_1, *prediction_2, close, strict=False)
    for position_1, heading_1, position_2, heading_2, maybe in rows:
        if not maybe or np.linalg.norm(position_2 - position_1) > v1.LENGTH:
            continue
        if utils.rotated_rectangles_intersect(
            (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, heading_1),
            (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, heading_2),
        ):
            return True
    return False


def predict_constant_speed(vehicle, times: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """``vehicle.predict_trajectory_constant_speed(times)``, without a deep copy for the
    kinematic ``Vehicle``.

    ``Vehicle.predict_trajectory_constant_speed`` deep-copies the vehicle (and with it the
    road and every vehicle) and steps the copy. For a vehicle whose class uses
    ``Vehicle.step`` and ``Vehicle.clip_actions`` unchanged, this replays the same arithmetic
    on floats, operation for operation (lane updates of the copy do not affect its motion).
    ``ControlledVehicle`` (and IDM) predictions along the route go to
    :func:`_predict_along_route`; any other class uses its own method.
    """
    cls = type(vehicle)
    if cls.predict_trajectory_constant_speed is ControlledVehicle.predict_trajectory_constant_speed:
        return _predict_along_route(vehicle, times)
    if not (
        cls.predict_trajectory_constant_speed is Vehicle.predict_trajectory_constant_speed
        and cls.step is Vehicle.step
        and cls.clip_actions is Vehicle.clip_actions
        and cls.act is Vehicle.act
    ):
        return vehicle.predict_trajectory_constant_speed(times)
    if vehicle.prediction_type == "zero_steering":
        steering = 0.0
    elif vehicle.prediction_type == "constant_steering":
        steering = vehicle.action["steering"]
    else:
        raise ValueError("Unknown predition type")
    acceleration = 0.0
    dts = np.diff(np.concatenate(([0.0], times)))
    x, y = vehicle.position  # float64 scalars, as the copy's position array holds
    heading, speed = vehicle.heading, vehicle.speed
    crashed, impact = vehicle.crashed, vehicle.impact
    half_length = vehicle.LENGTH / 2
    positions, headings = [], []
    for dt in dts:
        # Vehicle.clip_actions
        if crashed:
            steering = 0
            acceleration = -1.0 * speed
        steering = float(steering)
        acceleration = float(acceleration)
        if speed > vehicle.MAX_SPEED:
            acceleration = min(acceleration, 1.0 * (vehicle.MAX_SPEED - speed))
        elif speed < vehicle.MIN_SPEED:
            acceleration = max(acceleration, 1.0 * (vehicle.MIN_SPEED - speed))
        # Vehicle.step
        beta = np.arctan(1 / 2 * np.tan(steering))
        x = x + speed * np.cos(heading + beta) * dt
        y = y + speed * np.sin(heading + beta) * dt
        if impact is not None:
            x, y = x + impact[0], y + impact[1]
            crashed = True
            impact = None
        heading += speed * np.sin(beta) / half_length * dt
        speed += acceleration * dt
        positions.append(np.array([x, y]))
        headings.append(heading)
    return positions, headings


def _predict_along_route(vehicle, times: np.ndarray) -> tuple[list[np.ndarray], list[float]]:
    """``ControlledVehicle.predict_trajectory_constant_speed``, all times at once.

    The original calls ``RoadNetwork.position_heading_along_route`` once per time. Here the
    same walk along the route (subtract each passed lane's length while beyond it) runs on
    the array of longitudinal positions, element by element the same subtractions, and
    straight lanes give positions with the same element-wise operations as
    ``StraightLane.position``; other lanes use their own ``position`` / ``heading_at`` for
    each time.
    """
    network = vehicle.road.network
    current = vehicle.lane_index
    coordinates = vehicle.lane.local_coordinates(vehicle.position)
    route = vehicle.route or [current]

    def head(route_):  # position_heading_along_route's _get_route_head_with_id
        lane_index_ = route_[0]
        if lane_index_[2] is None:
            id_ = current[2] if current[2] < len(network.graph[current[0]][current[1]]) else 0
            lane_index_ = (lane_index_[0], lane_index_[1], id_)
        return lane_index_

    longitudinal = coordinates[0] + vehicle.speed * times
    lane = network.get_lane(head(route))
    owner = [lane] * len(times)
    moving = np.ones(len(times), dtype=bool)
    while len(route) > 1:
        moving &= longitudinal > lane.length
        if not moving.any():
            break
        longitudinal[moving] -= lane.length
        route = route[1:]
        lane = network.get_lane(head(route))
        for k in np.flatnonzero(moving).tolist():
            owner[k] = lane
    positions: list = [None] * len(times)
    headings: list = [None] * len(times)
    for lane in {id(o): o for o in owner}.values():
        ks = [k for k, o in enumerate(owner) if o is lane]
        if type(lane) is StraightLane:
            lon = longitudinal[ks]
            xy = lane.start + lon[:, None] * lane.direction + 0 * lane.direction_lateral
            for row, k in enumerate(ks):
                positions[k] = xy[row]
                headings[k] = lane.heading
        else:
            for k in ks:
                positions[k] = lane.position(longitudinal[k], 0)
                headings[k] = lane.heading_at(longitudinal[k])
    return positions, headings


# --- IDM traffic -------------------------------------------------------------------------------------
def _clip(x, low, high):
    """``np.clip`` for one number, without numpy's scalar overhead (NaN stays NaN)."""
    return low if x < low else (high if x > high else x)


class FastIDMMixin(_IDMBase):
    """IDM whose decisions skip numpy's per-call overhead on single numbers.

    Replaces ``IDMVehicle.act``, ``ControlledVehicle.steering_control`` / ``follow_road``,
    ``IDMVehicle.acceleration`` and ``RoadObject.lane_distance_to``: the same formulas in
    the same order, with ``np.clip`` on one float (microseconds each) replaced by
    comparisons, and lane coordinates memoised while the road acts
    (:func:`local_coordinates`). ``np.power``, ``np.dot``, ``np.tan``, ``np.arctan`` and
    ``np.arcsin`` stay numpy's (Python's ``math`` versions differ from them in the last bit on
    x86-64); ``math.cos`` / ``math.sin`` give numpy's values (a test checks it), so every value
    is the same to the bit.
    """

    impact: np.ndarray | None  # highway-env's attributes that the methods below assign
    target_lane_index: LaneIndex
    _direction_memo: tuple = (None, None)  # (heading object, its direction array)
    _velocity_memo: tuple = (None, None, None)  # (speed object, heading object, velocity array)

    # RoadObject.direction / Vehicle.velocity, memoised on the very heading (and speed) objects
    # they were computed from: every IDM decision asks for them several times between two
    # updates (its own gap, its followers' gaps, the observation). Callers only read them.
    @property
    def direction(self) -> np.ndarray:
        heading, direction = self._direction_memo
        if heading is not self.heading:
            heading = self.heading
            direction = np.array([np.cos(heading), np.sin(heading)])
            self._direction_memo = (heading, direction)
        return direction

    @property
    def velocity(self) -> np.ndarray:
        speed, heading, velocity = self._velocity_memo
        if speed is not self.speed or heading is not self.heading:
            speed, heading = self.speed, self.heading
            velocity = speed * self.direction
            self._velocity_memo = (speed, heading, velocity)
        return velocity

    def act(self, action=None):
        if self.crashed:
            return
        action = {}
        self.follow_road()
        if self.enable_lane_change:
            self.change_lane_policy()
        action["steering"] = _clip(
            self.steering_control(self.target_lane_index), -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE
        )
        front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.lane_index)
        action["acceleration"] = self.acceleration(
            ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
        )
        if self.lane_index != self.target_lane_index:
            front_vehicle, rear_vehicle = self.road.neighbour_vehicles(self, self.target_lane_index)
            target_idm_acceleration = self.acceleration(
                ego_vehicle=self, front_vehicle=front_vehicle, rear_vehicle=rear_vehicle
            )
            action["acceleration"] = min(action["acceleration"], target_idm_acceleration)
        action["acceleration"] = _clip(action["acceleration"], -self.ACC_MAX, self.ACC_MAX)
        Vehicle.act(self, action)

    def step(self, dt: float) -> None:
        # IDMVehicle.step (timer, then Vehicle.step) on floats: the same operations in the same
        # order, without the two-element arrays. np.tan / np.arctan stay numpy's (libm's differ
        # from them in the last bit here); math.cos / math.sin give numpy's values (tested).
        self.timer += dt
        self.clip_actions()
        beta = np.arctan(1 / 2 * np.tan(self.action["steering"]))
        speed, angle, position = self.speed, self.heading + beta, self.position
        position[0] += speed * math.cos(angle) * dt
        position[1] += speed * math.sin(angle) * dt
        if self.impact is not None:
            position += self.impact
            self.crashed = True
            self.impact = None
        self.heading += speed * math.sin(beta) / (self.LENGTH / 2) * dt
        self.speed += self.action["acceleration"] * dt
        self.on_state_update()

    def follow_road(self) -> None:
        lane = self.road.network.get_lane(self.target_lane_index)
        if lane.after_end(self.position, local_coordinates(self.road, lane, self)[0]):
            self.target_lane_index = self.road.network.next_lane(
                self.target_lane_index, route=self.route, position=self.position, np_random=self.road.np_random
            )

    def lane_distance_to(self, other, lane=None) -> float:
        if not other:
            return np.nan
        if not lane:
            lane = self.lane
        return local_coordinates(self.road, lane, other)[0] - local_coordinates(self.road, lane, self)[0]

    def steering_control(self, target_lane_index: LaneIndex) -> float:
        target_lane = self.road.network.get_lane(target_lane_index)
        lane_coords = local_coordinates(self.road, target_lane, self)
        lane_next_coords = lane_coords[0] + self.speed * self.TAU_PURSUIT
        lane_future_heading = target_lane.heading_at(lane_next_coords)
        lateral_speed_command = -self.KP_LATERAL * lane_coords[1]
        heading_command = np.arcsin(_clip(lateral_speed_command / utils.not_zero(self.speed), -1, 1))
        heading_ref = lane_future_heading + _clip(heading_command, -np.pi / 4, np.pi / 4)
        heading_rate_command = self.KP_HEADING * utils.wrap_to_pi(heading_ref - self.heading)
        slip_angle = np.arcsin(_clip(self.LENGTH / 2 / utils.not_zero(self.speed) * heading_rate_command, -1, 1))
        steering_angle = np.arctan(2 * np.tan(slip_angle))
        steering_angle = _clip(steering_angle, -self.MAX_STEERING_ANGLE, self.MAX_STEERING_ANGLE)
        return float(steering_angle)

    def acceleration(self, ego_vehicle, front_vehicle=None, rear_vehicle=None) -> float:
        if not ego_vehicle or not isinstance(ego_vehicle, Vehicle):
            return 0
        ego_target_speed = getattr(ego_vehicle, "target_speed", 0)
        if ego_vehicle.lane and ego_vehicle.lane.speed_limit is not None:
            ego_target_speed = _clip(ego_target_speed, 0, ego_vehicle.lane.speed_limit)
        acceleration = self.COMFORT_ACC_MAX * (
            1 - np.power(max(ego_vehicle.speed, 0) / abs(utils.not_zero(ego_target_speed)), self.DELTA)
        )
        if front_vehicle:
            d = ego_vehicle.lane_distance_to(front_vehicle)
            acceleration -= self.COMFORT_ACC_MAX * np.power(
                self.desired_gap(ego_vehicle, front_vehicle) / utils.not_zero(d), 2
            )
        return acceleration


class FastIDMVehicle(FastIDMMixin, IDMVehicle):
    """highway-env's ``IDMVehicle`` with :class:`FastIDMMixin` (merge traffic in fast mode)."""


# --- wiring -------------------------------------------------------------------------------------------
def make_fast(road: Road) -> Road:
    """Give a freshly built highway-env road (and its network) the fast classes, in place.

    Only the exact classes ``Road`` / ``RegulatedRoad`` / ``RoadNetwork`` are swapped (the
    fast classes add no state of their own; objects keep their reference to the same road);
    any other road class is left as it is. On an untested highway-env (also with an explicit
    ``fast=True``) the warning of :func:`highway_env_tested` is given once.
    """
    highway_env_tested()
    if type(road) is RegulatedRoad:
        road.__class__ = FastRegulatedRoad
    elif type(road) is Road:
        road.__class__ = FastRoad
    if type(road.network) is RoadNetwork:
        road.network.__class__ = FastRoadNetwork
    return road


class FastWorld(_WorldBase):
    """Mixin for a :class:`~mabench.scenarios.base.World`: ``_make_road`` builds highway-env's
    road as usual (same RNG calls), then :func:`make_fast` swaps its classes."""

    def _make_road(self, *args, **kwargs) -> None:
        super()._make_road(*args, **kwargs)
        make_fast(self.road)
