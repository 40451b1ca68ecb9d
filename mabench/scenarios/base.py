"""The scenario base class: a PettingZoo ``ParallelEnv`` on highway-env's road and traffic.

A scenario is highway-env's road network, lanes and IDM traffic (built by a highway-env env
class used only as a *world*: no spaces, no gym API) plus what a multi-agent benchmark needs
and highway-env does not give: stable agent ids, per-agent termination, a ``Dict`` observation
with physical-unit fields and a route, raw physical controls, and per-agent outcomes.

Writing a scenario
------------------
Subclass :class:`Scenario` and set:

- ``family`` (the entry-point name), ``description`` (one line), ``densities``
  (``{"easy": {option: value, ...}, ...}`` or ``{"default": {}}``), ``Config`` (a
  :class:`~mabench.scenarios.config.ScenarioConfig` subclass with your parameters) and
  ``world_class`` (a highway-env ``AbstractEnv`` subclass whose ``_make_road`` you reuse),
  optionally ``fast_world_class`` (the same with :class:`~mabench.scenarios.fast.FastWorld`
  mixed in, used when ``config.fast``);
- ``_populate()``: build the road and traffic on ``self.world`` and return one
  ``(vehicle, route)`` pair per agent, the ego first;
- ``_has_succeeded(agent, vehicle)``: the task-specific success test;
- optionally ``_has_exited_wrong(agent, vehicle)`` (default: never);
- ``max_controlled_vehicles``: how many agents ``_populate`` can place (default 8; 1 for a
  scenario with an ego only); ``mabench.testing`` and mabench's tests respect it;
- optionally ``_after_step()`` (traffic spawning, clean-up).

Then register it in your package's ``pyproject.toml``::

    [project.entry-points."mabench.scenarios"]
    roundabout = "my_package.roundabout:RoundaboutScenario"

and ``mabench.make("roundabout-easy")`` works. ``mabench.testing.check_scenario`` runs the
conformance checks mabench runs on its own scenarios.

Per step, for each live agent, in this order: ``collision`` (crashed into a vehicle or
obstacle), ``success``, ``wrong_exit`` (left by an exit that is not the agent's own:
``_has_exited_wrong``, the intersection's), ``offroad`` (on no lane at all), ``timeout``
(episode limit). Actions
are ``[acceleration m/s^2, steering rad]``; finite out-of-bound values are clipped to
``ACTION_LOW``/``ACTION_HIGH``; NaN, inf or a wrong shape raise :class:`MabenchError`.
"""

from __future__ import annotations

import numbers
import pickle
import types
import warnings
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.utils import are_polygons_intersecting
from highway_env.vehicle.kinematics import Vehicle
from pettingzoo import ParallelEnv

from mabench.conflicts import predict_conflicts
from mabench.errors import MabenchError, UnknownNameError
from mabench.scenarios import observation as obs_lib
from mabench.scenarios.config import ScenarioConfig
from mabench.scenarios.route import ROUTE_SPACING, Route

if TYPE_CHECKING:  # for the type checker, the World mixin extends the highway-env env class it is mixed into
    from highway_env.envs.common.abstract import AbstractEnv as _EnvBase

    from mabench.scenarios.render import Window
else:
    _EnvBase = object

ACTION_LOW = np.array([-5.0, -np.pi / 3])  #: [m/s^2, rad]
ACTION_HIGH = np.array([5.0, np.pi / 3])
OUTCOMES = ("success", "collision", "wrong_exit", "offroad", "timeout")
TERMINAL_OUTCOMES = ("success", "collision", "wrong_exit", "offroad")  #: terminations (timeout truncates)

# Reward (paper Section III-B, Table I): terminal values replace the step reward.
REWARD_COLLISION = -50.0
REWARD_OFFROAD = -10.0
REWARD_SUCCESS = 20.0
REWARD_WRONG_EXIT = 0.0  # not in the paper (it scores any exit); no bonus, no penalty
REWARD_ALIVE = 0.2
REWARD_SPEED = 1.5  # x min(v / v_max, 1.5)
REWARD_PROXIMITY = -2.0  # x (1 - 2 d)^2 when d = nearest / 30 m < 0.5
REWARD_SMOOTH = -0.3  # x |delta a| / a_max
REWARD_CENTER = 0.3  # x (1 - |lateral offset| / (lane width / 2)), floored at -1
#: the reward's terms, in the order of ``Scenario.reward_sums`` (``terminal``: the outcome's value)
REWARD_TERMS = ("alive", "speed", "proximity", "smoothness", "centring", "terminal")
LANE_WIDTH = 4.0  # [m] highway-env's default lane width
#: [m] centre to centre: how far an impact's partner (a collision highway-env predicted within a frame) can be
IMPACT_REACH = 8.0
AGENT_COLORS = [(220, 40, 40), (240, 150, 0), (170, 60, 200), (0, 170, 120), (230, 90, 160), (120, 120, 0)]

# --- reset cache ------------------------------------------------------------------------------------
# Attributes that reset() never changes (kept as they are on a restore: the API requires the
# very same space objects every call).
_STATIC_ATTRS = frozenset(
    {
        "density",
        "scenario_id",
        "render_mode",
        "config",
        "metadata",
        "possible_agents",
        "_obs_spaces",
        "_act_spaces",
        "_window",
    }
)
_RESET_CACHE: dict[tuple, bytes] = {}
_reset_cache_size = 0


def set_reset_cache(size: int) -> int:
    """Keep (per process) the state right after the last ``size`` seeded resets, and restore
    it when the same scenario (class, id, config) is reset with the same seed again, instead
    of rebuilding the road and warming up the traffic. 0 (the default) turns it off.

    A restore is the pickled state of the first reset: the same road, vehicles, routes,
    random generator state and observations, so the episode is the same to the bit (a test
    checks it). The leaderboard turns it on: it resets every (cell, seed) once per agent.
    Scenarios whose state cannot be pickled are simply not cached. Returns the previous size.
    """
    global _reset_cache_size
    previous, _reset_cache_size = _reset_cache_size, max(int(size), 0)
    _RESET_CACHE.clear()
    return previous


class World(_EnvBase):
    """Mixin that turns a highway-env ``AbstractEnv`` subclass into a bare road-and-traffic holder.

    It skips ``AbstractEnv.__init__`` (spaces, observation types, a first reset): mabench
    owns the episode loop. The highway-env methods that build roads and spawn traffic
    (``_make_road``, ``_spawn_vehicle``, ...) then run unchanged on it.
    """

    # IntersectionEnv._make_vehicles builds the ego through action_type.vehicle_class: every
    # mabench agent drives the same kinematic Vehicle (docs/decisions.md, Scenarios: not BicycleVehicle).
    action_type = types.SimpleNamespace(vehicle_class=Vehicle)

    def __init__(self, config: dict, np_random: np.random.Generator):  # noqa: D107
        self.config = self.default_config()
        self.config.update(config)
        self._np_random = np_random  # gymnasium.Env.np_random reads this
        self.road = None
        self.controlled_vehicles: list[Vehicle] = []
        self.render_mode = None
        self.viewer = None
        self.time = self.steps = 0


class Scenario(ParallelEnv):
    """Base class of every mabench scenario (see the module docstring)."""

    family: ClassVar[str] = ""
    description: ClassVar[str] = ""
    densities: ClassVar[dict[str, dict[str, Any]]] = {"default": {}}
    Config: ClassVar[type[ScenarioConfig]] = ScenarioConfig
    world_class: ClassVar[type[AbstractEnv]]
    fast_world_class: ClassVar[type[AbstractEnv] | None] = None  # used when config.fast
    metadata: dict[str, Any] = {
        "render_modes": ["human", "rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
        "name": "mabench",
    }
    #: the most controlled vehicles (agents) the scenario can place; 1 = the ego only
    max_controlled_vehicles: ClassVar[int] = 8
    render_scale: ClassVar[float] = 5.5  #: [px/m] of rendered frames
    render_centre: ClassVar[tuple[float, float] | None] = None  #: fixed view centre [m]; None follows the ego

    @classmethod
    def contract_problem(cls, name: str | None = None) -> str | None:
        """What a scenario class registered as ``name`` lacks of the contract (the module docstring),
        in one sentence; None when it has it all. mabench checks it when it discovers the class."""
        where = "(see mabench/scenarios/base.py)"
        if name is not None and cls.family != name:
            return f"its family is {cls.family!r} but it is registered as {name!r}: set family = {name!r}"
        d = cls.densities
        if not (isinstance(d, dict) and d and all(isinstance(k, str) and isinstance(v, dict) for k, v in d.items())):
            return f"densities must be a non-empty {{density: {{option: value}}}} dict, got {d!r}"
        if not isinstance(getattr(cls, "world_class", None), type):
            return f"it must set world_class, a highway-env env class whose _make_road it reuses {where}"
        if not (isinstance(cls.Config, type) and issubclass(cls.Config, ScenarioConfig)):
            return f"its Config must be a subclass of mabench.scenarios.config.ScenarioConfig, got {cls.Config!r}"
        for hook, signature in (
            ("_populate", "_populate(self)"),
            ("_has_succeeded", "_has_succeeded(self, agent, vehicle)"),
        ):
            if getattr(cls, hook) is getattr(Scenario, hook):
                return f"it must define {signature} {where}"
        return None

    def __init__(self, density: str = "default", render_mode: str | None = None, **options: Any):
        if density not in self.densities:
            raise UnknownNameError("density", density, self.densities, of=f"of {self.family!r}")
        self.density = density
        self.scenario_id = self.family if list(self.densities) == ["default"] else f"{self.family}-{density}"
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise MabenchError(
                f"{self.scenario_id}: render_mode must be None, 'human' (a live window) or 'rgb_array', "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self._window: Window | None = None
        k = options.get("controlled_vehicles")
        if isinstance(k, numbers.Integral) and not isinstance(k, bool) and k > self.max_controlled_vehicles:  # type: ignore[operator]  # typeshed's numbers.Integral has no __gt__
            # before the generic range (1-8), so that the bound given is this scenario's
            raise MabenchError(
                f"{self.scenario_id}: controlled_vehicles expects a value in [1, {self.max_controlled_vehicles}] "
                f"(the agents this scenario can place), got {k}"
            )
        self.config = self.Config.build({**self.densities[density], **options}, self.scenario_id)
        if self.config.controlled_vehicles > self.max_controlled_vehicles:
            raise MabenchError(
                f"{self.scenario_id}: controlled_vehicles expects a value in [1, {self.max_controlled_vehicles}] "
                f"(the agents this scenario can place), got {self.config.controlled_vehicles}"
            )
        self.metadata = {**self.metadata, "name": self.scenario_id, "render_fps": self.config.policy_frequency}
        k = self.config.controlled_vehicles
        self.possible_agents = ["ego"] + [f"agent_{i}" for i in range(1, k)]
        self.agents: list[str] = []
        self._obs_spaces = {a: obs_lib.observation_space() for a in self.possible_agents}
        self._act_spaces = {a: spaces.Box(ACTION_LOW, ACTION_HIGH, dtype=np.float64) for a in self.possible_agents}
        self._np_random: np.random.Generator | None = None
        self._noise_rng: np.random.Generator | None = None
        # the World (a highway-env env class, untyped) from reset() on; None before it and after close()
        self.world: Any = None
        self.t = 0  # control steps taken

    # --- registry -----------------------------------------------------------------------------
    @classmethod
    def describe(cls, density: str) -> str:
        """One line for ``mabench list``."""
        opts = ", ".join(f"{k}={v}" for k, v in cls.densities[density].items())
        return f"{cls.description} ({opts})" if opts else cls.description

    # --- spaces (the API requires the same object every call) --------------------------------
    def observation_space(self, agent: str) -> spaces.Dict:
        try:
            return self._obs_spaces[agent]
        except KeyError:
            raise UnknownNameError("agent id", agent, self.possible_agents) from None

    def action_space(self, agent: str) -> spaces.Box:
        try:
            return self._act_spaces[agent]
        except KeyError:
            raise UnknownNameError("agent id", agent, self.possible_agents) from None

    # --- hooks for subclasses -------------------------------------------------------------------
    def _world_config(self) -> dict:
        """highway-env config entries for the world (frequencies, traffic class, ...)."""
        return {
            "simulation_frequency": self.config.simulation_frequency,
            "policy_frequency": self.config.policy_frequency,
        }

    def _populate(self) -> list[tuple[Vehicle, Route]]:
        raise NotImplementedError

    def _has_succeeded(self, agent: str, vehicle: Vehicle) -> bool:
        raise NotImplementedError

    def _has_exited_wrong(self, agent: str, vehicle: Vehicle) -> bool:
        """Whether the agent left by an exit that is not its own (terminal ``wrong_exit``)."""
        return False

    def _after_step(self) -> None:
        """Called once per control step after observations and outcomes (spawning, clean-up)."""

    # --- episode loop ---------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        if options:  # accepted, as PettingZoo's API asks (its tests pass some), but not silently ignored
            warnings.warn(
                f"reset(options={options!r}) is ignored: a scenario's options are fixed when it is made; make a new "
                f"env with them, e.g. mabench.make({self.scenario_id!r}, "
                f"{', '.join(f'{k}={v!r}' for k, v in options.items())})",
                stacklevel=2,
            )
        key = None
        if _reset_cache_size and seed is not None and self.render_mode is None:
            key = (type(self).__module__, type(self).__qualname__, self.scenario_id, repr(self.config), int(seed))
            blob = _RESET_CACHE.get(key)
            if blob is not None:
                state, observations, infos = pickle.loads(blob)
                self.__dict__.update(state)
                return observations, infos
        observations, infos = self._reset(seed)
        if key is not None:
            state = {k: v for k, v in self.__dict__.items() if k not in _STATIC_ATTRS}
            try:
                blob = pickle.dumps((state, observations, infos), protocol=pickle.HIGHEST_PROTOCOL)
            except Exception:  # noqa: BLE001 -- an unpicklable scenario state: just not cached
                blob = None
            if blob is not None:
                while len(_RESET_CACHE) >= _reset_cache_size:
                    _RESET_CACHE.pop(next(iter(_RESET_CACHE)))
                _RESET_CACHE[key] = blob
        return observations, infos

    def _check_populated(self, pairs) -> list:
        """``_populate``'s result, checked: one ``(Vehicle, Route)`` pair per agent, the ego first."""
        name, n = type(self).__name__, len(self.possible_agents)
        expected = f"{name}._populate must return a list of (Vehicle, Route) pairs, one per agent (the ego first)"
        if not isinstance(pairs, list | tuple):
            raise MabenchError(f"{expected}; got {type(pairs).__name__}")
        for i, pair in enumerate(pairs):
            if not (isinstance(pair, tuple | list) and len(pair) == 2):
                raise MabenchError(f"{expected}; item {i} is {type(pair).__name__}, not a (Vehicle, Route) pair")
            if not (isinstance(pair[0], Vehicle) and isinstance(pair[1], Route)):
                got = ", ".join(type(x).__name__ for x in pair)
                raise MabenchError(f"{expected}; item {i} is ({got})")
        if len(pairs) != n:
            hint = (
                f"; if it can place only {len(pairs)}, set max_controlled_vehicles = {len(pairs)} on {name}"
                if 0 < len(pairs) < n
                else ""
            )
            raise MabenchError(f"{expected}: {n} with controlled_vehicles={n}; got {len(pairs)}{hint}")
        return list(pairs)

    def _reset(self, seed: int | None):
        if seed is not None or self._np_random is None:
            self._np_random, _ = seeding.np_random(seed)
        # perception noise has its own generator, so that noise never changes the traffic; an
        # unseeded reset continues it, as the traffic's generator continues
        if seed is not None or self._noise_rng is None:
            self._noise_rng = np.random.default_rng(None if seed is None else [int(seed), 0x6E6F6973])
        world_class = self.fast_world_class if self.config.fast and self.fast_world_class else self.world_class
        self.world = world_class(self._world_config(), self._np_random)
        pairs = self._check_populated(self._populate())
        self.agents = list(self.possible_agents)
        self.vehicles: dict[str, Vehicle] = {}
        self.routes: dict[str, Route] = {}
        for i, (agent, (vehicle, route)) in enumerate(zip(self.agents, pairs)):
            vehicle.color = AGENT_COLORS[i % len(AGENT_COLORS)]
            self.vehicles[agent], self.routes[agent] = vehicle, route
            route.reset_projection()
        self.world.controlled_vehicles = [self.vehicles[a] for a in self.agents]
        self._lane_list = self.world.road.network.lanes_list()
        self.t = 0
        self._prev_acc = {a: 0.0 for a in self.agents}
        self._progress: dict[str, tuple[float, float, float]] = {}
        self.returns = {a: 0.0 for a in self.agents}
        self.reward_sums = {a: np.zeros(len(REWARD_TERMS)) for a in self.agents}  # per term, over the episode
        self.outcomes: dict[str, str] = {}
        self.collided_with: dict[str, str] = {}
        observations = self._observe(self.agents)
        infos = {a: self._info(a, None) for a in self.agents}
        return observations, infos

    def step(self, actions: dict[str, Any]):
        if self.world is None:
            raise MabenchError("step() called before reset() or after close(): call reset(seed=...) first")
        if not self.agents:
            raise MabenchError("step() called on a finished episode: call reset() first")
        controls = self._check_actions(actions)
        for agent, (acc, steer) in controls.items():
            self.vehicles[agent].act({"acceleration": acc, "steering": steer})
        frames = self.config.simulation_frequency // self.config.policy_frequency
        dt = 1.0 / self.config.simulation_frequency
        road = self.world.road
        watched = [a for a in self.agents if not self.vehicles[a].crashed]
        for _ in range(frames):
            road.act()
            road.step(dt)
            hit = [a for a in watched if self.vehicles[a].crashed]
            if hit:  # who hit whom, decided in the frame of the crash (see _collision_partner)
                for agent in hit:
                    self.collided_with[agent] = self._collision_partner(agent)
                watched = [a for a in watched if a not in hit]
        self.t += 1
        self.world.time = self.t / self.config.policy_frequency
        self.world.steps += frames

        live = list(self.agents)
        outcomes = {a: self._outcome(a) for a in live}
        observations = self._observe(live)
        rewards, terminations, truncations, infos = {}, {}, {}, {}
        for agent in live:
            outcome = outcomes[agent]
            rewards[agent] = self._reward(agent, outcome, controls[agent][0])
            self.returns[agent] += rewards[agent]
            terminations[agent] = outcome in TERMINAL_OUTCOMES
            truncations[agent] = outcome == "timeout"
            if outcome is not None:
                self.outcomes[agent] = outcome
            infos[agent] = self._info(agent, outcome, rewards[agent])
        for agent in live:
            finished = outcomes[agent]
            if finished is not None:
                self._retire(agent, finished)
        self._after_step()
        return observations, rewards, terminations, truncations, infos

    def _check_actions(self, actions: Any) -> dict[str, tuple[float, float]]:
        if not isinstance(actions, dict):
            raise MabenchError(
                f"actions must be a dict {{agent_id: [acceleration, steering]}}, got {type(actions).__name__}"
            )
        unknown = [a for a in actions if a not in self.agents]
        finished = [a for a in unknown if a in self.outcomes]
        if finished:
            a = finished[0]
            raise MabenchError(
                f"actions for {a!r}, which has finished ({self.outcomes[a]}): send actions only for the live agents, "
                f"env.agents = {self.agents}"
            )
        if unknown:
            raise UnknownNameError("live agent in actions", unknown[0], self.agents)
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise MabenchError(f"actions are missing for live agents {missing}; live agents: {self.agents}")
        controls = {}
        for agent, action in actions.items():
            if action is None:
                raise MabenchError(
                    f"action for {agent!r}: expected 2 numbers [acceleration m/s^2, steering rad], got None "
                    "(does the agent's act() return its action?)"
                )
            try:
                arr = np.asarray(action, dtype=float)
            except (TypeError, ValueError):
                raise MabenchError(
                    f"action for {agent!r}: expected 2 numbers [acceleration m/s^2, steering rad], got {action!r}"
                ) from None
            if arr.shape != (2,):
                raise MabenchError(
                    f"action for {agent!r}: expected shape (2,) [acceleration m/s^2, steering rad], got shape {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise MabenchError(f"action for {agent!r}: expected finite values, got {arr.tolist()}")
            arr = np.clip(arr, ACTION_LOW, ACTION_HIGH)
            controls[agent] = (float(arr[0]), float(arr[1]))
        return controls

    def _outcome(self, agent: str) -> str | None:
        vehicle = self.vehicles[agent]
        if vehicle.crashed:
            return "collision"
        if self._has_succeeded(agent, vehicle):
            return "success"
        if self._has_exited_wrong(agent, vehicle):
            return "wrong_exit"
        if self._is_offroad(vehicle):
            return "offroad"
        if self.t >= self.config.episode_steps:
            return "timeout"
        return None

    def _collision_partner(self, agent: str) -> str:
        """What a controlled car that has just crashed hit: another agent's id (its car, or its
        wreck), ``"traffic"`` (a vehicle no agent controls) or ``"obstacle"`` (a road object, e.g.
        the merge's end-of-ramp obstacle).

        highway-env marks both parties of a collision (``crashed`` on vehicles, ``crashed`` or
        ``hit`` on objects) and records no partner, so the partner is decided at the end of the
        physics frame in which the crash happened: the party whose footprint the car's overlaps
        (highway-env's crash test; the nearest, centre to centre, if several do), else the
        nearest marked party (marks stay for the rest of the episode, so an older wreck nearby
        is marked too: it is not blamed while another party touches the car). A car fast enough to reach an
        obstacle within one frame crashes by highway-env's *impact* instead: it is marked and moved
        against the obstacle, which is not marked; then the partner is the nearest road object or
        car within ``IMPACT_REACH`` m. ``"unknown"`` if there is none either.
        """
        vehicle, road = self.vehicles[agent], self.world.road
        owner = {id(v): a for a, v in self.vehicles.items()}

        def name(obj) -> str:
            return owner.get(id(obj)) or ("traffic" if isinstance(obj, Vehicle) else "obstacle")

        def distance(obj) -> float:
            return float(np.hypot(*(np.asarray(obj.position) - vehicle.position)))

        # first the parties whose footprint the car's touches now (highway-env's own crash test),
        # so that an older wreck or crashed car nearby is not blamed for a new crash
        polygon, still = vehicle.polygon(), np.zeros(2)
        touching = [
            obj
            for obj in (*road.vehicles, *road.objects)
            if obj is not vehicle
            and getattr(obj, "collidable", True)
            and distance(obj) <= (vehicle.diagonal + obj.diagonal) / 2
            and are_polygons_intersecting(polygon, obj.polygon(), still, still)[0]
        ]
        if touching:
            return name(min(touching, key=distance))

        def nearest(marked_only: bool, reach: float) -> str:
            best, best_d = "unknown", reach
            for obj in (*road.vehicles, *road.objects):
                if obj is vehicle or (
                    marked_only and not (getattr(obj, "crashed", False) or getattr(obj, "hit", False))
                ):
                    continue
                d = distance(obj)
                if d < best_d:
                    best, best_d = name(obj), d
            return best

        best = nearest(True, np.inf)
        return best if best != "unknown" else nearest(False, IMPACT_REACH)

    def _is_offroad(self, vehicle: Vehicle) -> bool:
        """Off every lane (highway-env's ``on_road`` only checks the closest lane)."""
        if vehicle.on_road:
            return False
        return not any(lane.on_lane(vehicle.position) for lane in self._lane_list)

    def _retire(self, agent: str, outcome: str) -> None:
        """Remove a finished agent; a crashed car stays on the road as a wreck."""
        self.agents.remove(agent)
        vehicle = self.vehicles[agent]
        if outcome != "collision":
            self.world.road.vehicles.remove(vehicle)
            self.world.controlled_vehicles.remove(vehicle)

    # --- observation, reward, info --------------------------------------------------------------
    def _others_table(self) -> tuple[list[Vehicle], np.ndarray]:
        vehicles = self.world.road.vehicles
        table = np.array([[v.position[0], v.position[1], *v.velocity, v.heading] for v in vehicles]).reshape(-1, 5)
        return vehicles, table

    def _observe(self, agents: list[str]) -> dict[str, dict[str, np.ndarray]]:
        vehicles, table = self._others_table()
        index = {id(v): i for i, v in enumerate(vehicles)}
        out = {}
        sigma = self.config.observation_noise
        for agent in agents:
            vehicle = self.vehicles[agent]
            i = index.get(id(vehicle))
            others = np.delete(table, i, axis=0) if i is not None else table
            out[agent] = self._observe_one(agent, vehicle, others)
            if sigma > 0:
                assert self._noise_rng is not None  # made by _reset
                out[agent] = obs_lib.add_noise(out[agent], sigma, self._noise_rng, self._obs_spaces[agent])
        return out

    def _observe_one(self, agent: str, vehicle: Vehicle, others: np.ndarray) -> dict[str, np.ndarray]:
        c = self.config
        pos = np.asarray(vehicle.position, dtype=float)
        heading = float(np.arctan2(np.sin(vehicle.heading), np.cos(vehicle.heading)))
        speed = float(vehicle.speed)
        neighbours, nearest = obs_lib.nearest_neighbours(pos, others, c.perception_distance)
        route = self.routes[agent]
        s, lateral = route.project(pos)
        waypoints = route.waypoints(s)
        conflicts = predict_conflicts(waypoints, speed, neighbours)
        ahead = [int(round(d / ROUTE_SPACING)) for d in obs_lib.LOOKAHEAD]
        if ahead[-1] < len(waypoints):
            pts, limit = waypoints[ahead, :2], waypoints[ahead[-1], 3]
        else:  # a custom, shorter route field: ask the route itself
            ext = route.waypoints(s, ahead[-1] + 1)
            pts, limit = ext[ahead, :2], ext[-1, 3]
        nav = obs_lib.navigation(pos, heading, lateral, route.heading_at(s), pts, limit, speed)
        progress = min(s / route.goal_s, 1.0) if route.goal_s > 0 else 1.0
        self._progress[agent] = (progress, lateral, nearest)
        own = np.array([pos[0], pos[1], *vehicle.velocity, heading])
        feats = obs_lib.features(
            own,
            neighbours,
            speed,
            progress,
            nearest,
            conflicts.nearest_distance,
            1.0 - self.t / c.episode_steps,
            c.v_max,
        )
        return {
            "features": feats,
            "state": np.array([pos[0], pos[1], heading, speed]),
            "neighbours": neighbours,
            "route": waypoints,
            "navigation": nav,
        }

    def _reward(self, agent: str, outcome: str | None, acceleration: float) -> float:
        sums = self.reward_sums[agent]
        terminals: dict[str | None, float] = {
            "collision": REWARD_COLLISION,
            "offroad": REWARD_OFFROAD,
            "success": REWARD_SUCCESS,
            "wrong_exit": REWARD_WRONG_EXIT,
        }
        terminal = terminals.get(outcome)
        if terminal is not None:
            sums[5] += terminal
            return terminal
        _, lateral, nearest = self._progress[agent]
        v = self.vehicles[agent].speed
        d = min(nearest / obs_lib.NEAREST_RANGE, 1.0)
        speed = REWARD_SPEED * min(v / self.config.v_max, 1.5)
        proximity = REWARD_PROXIMITY * (1.0 - 2.0 * d) ** 2 if d < 0.5 else 0.0
        smooth = REWARD_SMOOTH * abs(acceleration - self._prev_acc[agent]) / ACTION_HIGH[0]
        centre = REWARD_CENTER * max(1.0 - abs(lateral) / (LANE_WIDTH / 2), -1.0)
        r = REWARD_ALIVE + speed  # summed in this order, as always (the same floats)
        if d < 0.5:
            r += proximity
        r += smooth
        r += centre
        sums[:5] += (REWARD_ALIVE, speed, proximity, smooth, centre)
        self._prev_acc[agent] = acceleration
        return float(r)

    def _info(self, agent: str, outcome: str | None, reward: float | None = None) -> dict[str, Any]:
        info: dict[str, Any] = {"step": self.t, "progress": self._progress[agent][0]}
        if outcome is not None:
            # Only on the agent's last step: vector envs merge the next episode's reset infos
            # into the final step's, and a None would hide the outcome.
            info["outcome"] = outcome
            info["return"] = self.returns[agent]
            info["speed"] = float(self.vehicles[agent].speed)
            info["reward_terms"] = {k: float(v) for k, v in zip(REWARD_TERMS, self.reward_sums[agent], strict=True)}
            if outcome == "collision":
                info["collided_with"] = self.collided_with.get(agent, "unknown")
        return info

    # --- rendering ------------------------------------------------------------------------------
    def render(self):
        """``rgb_array``: the frame (H, W, 3) uint8; ``human``: show it in a window, return None."""
        if self.render_mode is None or self.world is None:
            return None
        from mabench.scenarios.render import Window, render_frame

        frame = render_frame(self)
        if self.render_mode == "rgb_array":
            return frame
        if self._window is None:
            self._window = Window(f"mabench {self.scenario_id}")
        self._window.show(frame, self.metadata["render_fps"])
        return None

    def close(self) -> None:
        if self._window is not None:
            self._window.close()
            self._window = None
        self.world = None

    @property
    def unwrapped(self):
        return self

    @property
    def np_random(self) -> np.random.Generator:
        if self._np_random is None:
            self._np_random, _ = seeding.np_random(None)
        return self._np_random
