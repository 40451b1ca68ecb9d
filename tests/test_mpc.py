"""The MPC agent on synthetic observations, closed loop with the NumPy bicycle (no env)."""

import dataclasses

import numpy as np
import pytest

from mabench.agents.mpc import CollisionAvoidance, MPCAgent, MPCController, build_problem, f_d, f_d_numpy, make_mpc
from mabench.agents.mpc.controller import project_on_path, sample_reference
from mabench.agents.mpc.model import A_MAX, DELTA_MAX, N

K = 50  # route waypoints, 1 m apart (observation contract)


def route_from(x: float, y: float, h: float, radius: float | None = None, k: int = K) -> np.ndarray:
    """(k, 3) route from pose (x, y, h): straight, or a circular arc turning left if radius > 0."""
    s = np.arange(k, dtype=float)
    if radius is None:
        return np.stack([x + s * np.cos(h), y + s * np.sin(h), np.full(k, h)], axis=1)
    hh = h + s / radius
    cx, cy = x - radius * np.sin(h), y + radius * np.cos(h)
    return np.stack([cx + radius * np.sin(hh), cy - radius * np.cos(hh), hh], axis=1)


def observation(state, route, neighbours=None) -> dict:
    return {
        "state": np.asarray(state, dtype=float),
        "neighbours": np.zeros((9, 6)) if neighbours is None else neighbours,
        "route": route,
        "features": np.zeros(86),
    }


def simulate(state, action):
    """highway-env's kinematic Vehicle: the action held for 3 substeps at 30 Hz."""
    for _ in range(3):
        state = f_d_numpy(state, action, 1.0 / 30.0)
    return state


def closed_loop(agent, state, track, steps=60, neighbours=None):
    """Run ``steps`` steps on a track ("straight" along y = 0, or a circle of radius 30 m
    centred (0, 30)); the route is re-generated from the car's projection, as the env does.
    Returns lateral errors, actions, states."""
    agent.reset("ego")
    state = np.asarray(state, dtype=float)
    errs, actions, states = [], [], [state]
    for _ in range(steps):
        if track == "straight":
            route, err = route_from(state[0], 0.0, 0.0), state[1]
        else:
            r = 30.0
            ang = np.arctan2(state[0], r - state[1])
            route = route_from(r * np.sin(ang), r - r * np.cos(ang), ang, radius=r)
            err = np.hypot(state[0], state[1] - r) - r
        nb = neighbours(state) if callable(neighbours) else neighbours
        a = agent.act(observation(state, route, nb))
        errs.append(abs(err))
        actions.append(a)
        state = simulate(state, a)
        states.append(state)
    return np.array(errs), np.array(actions), np.array(states)


@pytest.fixture(scope="module")
def agent():
    return MPCAgent()


def test_model_numpy_matches_casadi():
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.uniform([-50, -50, -4, 0], [50, 50, 4, 30])
        u = rng.uniform([-5, -1], [5, 1])
        assert np.allclose(np.asarray(f_d(x, u)).ravel(), f_d_numpy(x, u), atol=1e-12)
    # highway-env's kinematic step: beta = atan(0.5 tan delta), h' = v sin(beta) / 2.5
    x, u = np.array([0.0, 0.0, 0.3, 10.0]), np.array([1.0, 0.2])
    beta = np.arctan(0.5 * np.tan(0.2))
    expect = [10 * np.cos(0.3 + beta) * 0.1, 10 * np.sin(0.3 + beta) * 0.1, 0.3 + 10 * np.sin(beta) / 2.5 * 0.1, 10.1]
    assert np.allclose(f_d_numpy(x, u), expect)


def test_reference_sampling():
    route = route_from(0.0, 0.0, 0.0)
    assert project_on_path(route, np.array([10.3, 1.0])) == pytest.approx(10.3)
    ref = sample_reference(route, np.array([2.0, 0.5]), np.full(N + 1, 10.0))
    assert ref.shape == (N + 1, 4)
    assert np.allclose(ref[:, 0], 2.0 + np.arange(N + 1))  # 1 m apart at 10 m/s
    assert np.allclose(ref[:, 1:3], 0.0)
    stop = sample_reference(route, np.array([2.0, 0.5]), np.zeros(N + 1))
    assert np.allclose(stop[:, 0], 2.0)  # zero speed: the points collapse at the car
    # beyond the route's end the route is extended straight
    far = sample_reference(route[:5], np.array([0.0, 0.0]), np.full(N + 1, 10.0))
    assert np.allclose(far[:, 0], np.arange(N + 1)) and np.allclose(far[:, 1], 0.0)


def numpy_reference(route, position, v_ref, ts=0.1):
    """``sample_reference`` in NumPy (projection, np.unwrap, np.interp: the implementation before the
    compiled one)."""
    s_path = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(route[:, :2], axis=0).T))])
    s0 = 0.0
    if len(route) > 1:  # the first closest segment, then the arc length on it
        a, d = route[:-1, :2], np.diff(route[:, :2], axis=0)
        len2 = np.einsum("ij,ij->i", d, d)
        w = position[:2] - a
        t = np.clip(np.einsum("ij,ij->i", w, d) / np.maximum(len2, 1e-12), 0.0, 1.0)
        r = w - t[:, None] * d
        i = int(np.argmin(np.einsum("ij,ij->i", r, r)))
        s0 = s_path[i] + t[i] * np.sqrt(len2[i])
    v_ref = np.maximum(v_ref, 0.0)
    s = s0 + ts * np.concatenate([[0.0], np.cumsum(v_ref[:-1])])
    heading = np.unwrap(route[:, 2])
    ref = np.empty((len(s), 4))
    ref[:, 3] = v_ref
    if len(route) == 1:
        ref[:, 0] = route[0, 0] + (s - s0) * np.cos(heading[0])
        ref[:, 1] = route[0, 1] + (s - s0) * np.sin(heading[0])
        ref[:, 2] = heading[0]
        return ref
    keep = np.concatenate([[True], np.diff(s_path) > 1e-9])
    s_path, xy, heading = s_path[keep], route[keep, :2], heading[keep]
    sc, beyond = np.minimum(s, s_path[-1]), np.maximum(s - s_path[-1], 0.0)
    ref[:, 0] = np.interp(sc, s_path, xy[:, 0]) + beyond * np.cos(heading[-1])
    ref[:, 1] = np.interp(sc, s_path, xy[:, 1]) + beyond * np.sin(heading[-1])
    ref[:, 2] = np.interp(sc, s_path, heading)
    return ref


def test_compiled_reference_matches_numpy():
    rng = np.random.default_rng(5)
    turn = route_from(3.0, -2.0, 2.8, radius=12.0)  # a left turn whose heading passes +pi
    turn[:, 2] = np.arctan2(np.sin(turn[:, 2]), np.cos(turn[:, 2]))  # wrapped, as observations are
    assert np.abs(np.diff(turn[:, 2])).max() > np.pi  # the route does wrap
    padded = np.vstack([turn[:30], np.repeat(turn[29:30], 20, axis=0)])  # repeated end point
    routes = [route_from(0.0, 0.0, 0.3), route_from(5.0, 1.0, -1.0, radius=-20.0), turn, padded, turn[:3], turn[:1]]
    for route in routes:
        for _ in range(60):
            position = route[rng.integers(len(route)), :2] + rng.normal(0.0, 1.5, 2)
            v = [np.full(N + 1, 10.0), np.zeros(N + 1), np.linspace(12.0, 0.0, N + 1), rng.uniform(-1.0, 30.0, N + 1)]
            for v_ref in v:
                np.testing.assert_array_equal(
                    sample_reference(route, position, v_ref), numpy_reference(route, position, v_ref)
                )


@pytest.mark.parametrize("track", ["straight", "curved"])
def test_tracks_route_closed_loop(agent, track):
    start = [0.0, 0.4, 0.05, 8.0] if track == "straight" else [0.0, 0.3, 0.0, 8.0]
    errs, actions, states = closed_loop(agent, start, track)
    assert errs[20:].max() < 0.3, errs
    assert errs.max() < 0.6
    assert abs(states[-1, 3] - 10.0) < 0.3  # reaches the nominal speed
    assert agent.solver_failures == 0


def test_respects_input_bounds(agent, monkeypatch):
    # far off the route, misaligned, slow: the unconstrained optimum would be large inputs. The
    # controller clips what it returns, so the bounds are checked on the solver's own plans
    # (every input of every solve, before any clipping), and the acceleration bound must be reached.
    plans = []
    problem_class = type(agent.controller.problem)
    original = problem_class.inputs

    def spy(self, z):
        us = original(self, z)
        plans.append(np.array(us, dtype=float))
        return us

    monkeypatch.setattr(problem_class, "inputs", spy)
    errs, actions, states = closed_loop(agent, [0.0, 4.0, -1.2, 1.0], "straight", steps=40)
    raw = np.concatenate(plans)
    assert len(plans) >= 40 and agent.solver_failures == 0
    assert np.all(np.abs(raw[:, 0]) <= A_MAX + 1e-6) and np.all(np.abs(raw[:, 1]) <= DELTA_MAX + 1e-6)
    assert np.abs(raw[:, 0]).max() > 0.99 * A_MAX, np.abs(raw).max(axis=0)
    assert actions.dtype == np.float64 and actions.shape[1] == 2
    assert np.all(states[:, 3] >= -1e-6)  # the speed bound holds through the plant
    assert errs[-1] < 0.5


def test_heading_error_wraps_across_pi(agent):
    # route pointing -x (heading +pi - 0.01), car heading -pi + 0.01: the same direction.
    # Unwrapped, the heading error is ~2 pi and the plan twists away from the route.
    agent.reset("ego")
    state = np.array([0.0, 0.0, -np.pi + 0.01, 8.0])
    h_route = np.pi - 0.01
    headings = []
    for _ in range(30):
        route = route_from(state[0], state[1], h_route)
        a = agent.act(observation(state, route))
        assert abs(a[1]) < 0.1  # no full-lock spin
        plan = agent.last_plan
        assert np.abs(np.angle(np.exp(1j * (plan[:, 2] - h_route)))).max() < 0.05
        d = plan[:, :2] - route[0, :2]
        lateral = -d[:, 0] * np.sin(h_route) + d[:, 1] * np.cos(h_route)
        assert np.abs(lateral).max() < 0.1  # the plan stays on the route
        state = simulate(state, a)
        headings.append(state[2])
    assert np.ptp(np.unwrap(headings)) < 0.1
    assert abs(np.angle(np.exp(1j * (state[2] - h_route)))) < 0.05


def test_route_heading_crossing_pi_is_followed(agent):
    # a left turn whose heading column goes through +pi (and is given wrapped to (-pi, pi])
    agent.reset("ego")
    r = 30.0
    state = np.array([0.0, 0.0, np.pi - 0.5, 8.0])
    errs = []
    for _ in range(40):
        cx, cy = -r * np.sin(np.pi - 0.5), r * np.cos(np.pi - 0.5)  # circle centre (fixed)
        ang = np.arctan2(state[1] - cy, state[0] - cx)  # polar angle of the car
        h = ang + np.pi / 2
        route = route_from(cx + r * np.cos(ang), cy + r * np.sin(ang), h, radius=r)
        route[:, 2] = np.angle(np.exp(1j * route[:, 2]))  # wrapped, as an env would give it
        a = agent.act(observation(state, route))
        state = simulate(state, a)
        errs.append(abs(np.hypot(state[0] - cx, state[1] - cy) - r))
    assert max(errs) < 0.3
    assert agent.solver_failures == 0


def test_warm_start_changes_only_the_time():
    warm, cold = MPCAgent(warm_start=True), MPCAgent(warm_start=False)
    errs, actions, states = closed_loop(warm, [0.0, 0.3, 0.0, 8.0], "curved", steps=40)
    cold.reset("ego")
    r = 30.0
    for state, a in zip(states[:-1], actions):
        ang = np.arctan2(state[0], r - state[1])
        route = route_from(r * np.sin(ang), r - r * np.cos(ang), ang, radius=r)
        assert np.allclose(cold.act(observation(state, route)), a, atol=1e-4)


def test_sqp_method_finds_the_same_optimum():
    ipopt, sqp = MPCAgent(), MPCAgent(method="sqp")
    _, actions, states = closed_loop(ipopt, [0.0, 0.3, 0.0, 8.0], "curved", steps=30)
    _, actions_sqp, _ = closed_loop(sqp, [0.0, 0.3, 0.0, 8.0], "curved", steps=30)
    assert np.allclose(actions, actions_sqp, atol=1e-4)


class _FailingSolver:
    """Stands in for the CasADi solver: returns garbage and a failed status."""

    def __init__(self, real, raise_error=False):
        self.real, self.raise_error = real, raise_error

    def __call__(self, **kwargs):
        if self.raise_error:
            raise RuntimeError("simulated solver crash")
        out = self.real(**kwargs)
        return out

    def stats(self):
        return {"success": False, "return_status": "Maximum_Iterations_Exceeded"}


def assert_same_closed_loop(first: MPCController, second: MPCController) -> None:
    """Drive both controllers through the same 12-step track-then-brake loop on a curve: the
    same inputs, warm starts (primal and dual) and statuses, to the bit, at every step."""
    route = route_from(0.0, 0.0, 0.0, radius=25.0)
    state = np.array([0.0, 0.4, 0.05, 6.0])
    for k in range(12):
        v_ref = 10.0 if k < 6 else 2.0
        a, b = first.track(state, route, v_ref), second.track(state, route, v_ref)
        assert np.array_equal(a, b)
        assert np.array_equal(first._z, second._z) and np.array_equal(first._lam_x, second._lam_x)
        assert np.array_equal(first._lam_g, second._lam_g) and first.last_status == second.last_status
        assert first.solver_failures == second.solver_failures
        state = simulate(state, b)


@pytest.mark.parametrize("method", ["ipopt", "sqp"])
def test_buffered_solver_equals_the_plain_call_to_the_bit(method):
    """The controller solves through ``Function.buffer()``; it must give exactly what
    ``solver(**kwargs)`` gives (warm and cold starts), report its own stats, and hand out
    results that the next call does not overwrite."""
    from mabench.agents.mpc.controller import BufferedSolver

    plain = MPCController(method=method)
    buffered = MPCController(method=method)
    plain._solver = lambda pb=None: plain.problem.solver  # the kwargs path
    assert_same_closed_loop(plain, buffered)
    assert isinstance(buffered._call, BufferedSolver)
    # cold start (no multipliers given): the buffer takes the solver's default inputs
    solver = buffered.problem.solver
    call = BufferedSolver(solver)
    args = dict(
        x0=np.zeros(buffered.problem.n_z),
        p=buffered.last_params,
        lbx=buffered.problem.lbx,
        ubx=buffered.problem.ubx,
        lbg=buffered.problem.lbg,
        ubg=buffered.problem.ubg,
    )
    ref = solver(**args)
    out = call(**args)
    x_first = out["x"].copy()
    for name in ref:
        assert np.array_equal(np.asarray(ref[name]).ravel(), out[name], equal_nan=True), name
    assert call.stats()["iter_count"] == solver.stats()["iter_count"]
    # the controller keeps copies: another solve leaves its warm start untouched
    z = buffered._z.copy()
    call(**{**args, "p": plain.last_params})
    assert np.array_equal(buffered._z, z) and not np.shares_memory(buffered._z, call.outputs["x"])
    assert np.array_equal(x_first, np.asarray(ref["x"]).ravel())
    with pytest.raises(KeyError, match="unknown solver inputs"):
        call(x_init=np.zeros(3))


@pytest.mark.parametrize("raise_error", [False, True])
def test_solver_failure_falls_back_without_raising(raise_error):
    agent = MPCAgent()
    agent.reset("ego")
    state = np.array([0.0, 0.2, 0.0, 8.0])
    obs = observation(state, route_from(0.0, 0.0, 0.0))
    real = agent.controller.problem
    failing = dataclasses.replace(real, solver=_FailingSolver(real.solver, raise_error))

    # no previous plan: brake, wheels straight
    agent.controller.problem = failing
    a = agent.act(obs)
    assert np.allclose(a, [-A_MAX, 0.0]) and agent.solver_failures == 1

    # with a plan: the plan's next input
    agent.reset("ego")
    agent.controller.problem = real
    agent.act(obs)
    planned_next = agent.controller._plan_u[0].copy()
    agent.controller.problem = failing
    a = agent.act(observation(simulate(state, np.zeros(2)), obs["route"]))
    assert np.allclose(a, planned_next)
    assert agent.solver_failures == 2
    # and the next success recovers with a cold start
    agent.controller.problem = real
    agent.act(obs)
    assert agent.solver_failures == 2 and agent.controller.last_status == "Solve_Succeeded"


def test_failures_raise_from_the_buffer_and_match_the_reported_status():
    """The controller takes a returning buffered call as a success without reading stats()
    (the solver is built with ``error_on_fail``). With an iteration limit that makes some
    solves fail and some succeed, it must count the same failures, in the same steps, with
    the same statuses and warm starts, as the plain call judged by ``stats()["success"]``."""
    first, second = MPCController(max_iter=10), MPCController(max_iter=10)
    first._solver = lambda pb=None: first.problem.solver  # the kwargs path; success read from stats()
    assert_same_closed_loop(first, second)
    assert 0 < second.solver_failures < 12 and second._call.raises_on_failure
    with pytest.raises(RuntimeError, match="process failed"):  # a failure does raise
        MPCController(max_iter=0)._solver()(
            x0=np.zeros(second.problem.n_z),
            p=second.last_params,
            lbx=second.problem.lbx,
            ubx=second.problem.ubx,
            lbg=second.problem.lbg,
            ubg=second.problem.ubg,
        )


def test_a_solver_that_does_not_raise_is_judged_by_its_stats():
    """A problem built without ``error_on_fail`` says so, and its failures are still counted."""
    from mabench.agents.mpc import problem as P

    quiet = MPCController(max_iter=10)
    quiet.problem = P.make_problem({**P.ipopt_options(10, 1e-6, "exact", True), "error_on_fail": False})
    assert not quiet.problem.raises_on_failure
    reference = MPCController(max_iter=10)
    assert_same_closed_loop(quiet, reference)
    assert quiet.solver_failures > 0 and not quiet._call.raises_on_failure


def test_max_iter_zero_counts_as_failure():
    agent = MPCAgent(max_iter=0)
    agent.reset("ego")
    a = agent.act(observation([0.0, 0.0, 0.0, 0.0], route_from(0.0, 0.0, 0.0)))
    assert agent.solver_failures == 1
    assert agent.controller.last_status == "Maximum_Iterations_Exceeded"  # IPOPT's, not the exception's
    assert np.allclose(a, [0.0, 0.0])  # braking at standstill never commands reversing


def test_conflict_slows_the_ego_and_lowers_only():
    # A car from the right reaches x = 20 when the ego does (10 m/s, both). Its corridor
    # (d_min = 3.5 m) starts at x = 17 on the ego route: the ramp stops the ego stop_margin
    # = 7 m before that, at x = 10, and it waits there while the car passes.
    def crossing(state):
        nb = np.zeros((9, 6))
        t = crossing.t
        nb[0] = [1.0, 20.0, -20.0 + 10.0 * t, 0.0, 10.0, np.pi / 2]
        crossing.t += 0.1
        return nb

    crossing.t = 0.0
    agent = MPCAgent(avoidance="cautious")
    _, actions, states = closed_loop(agent, [0.0, 0.0, 0.0, 10.0], "straight", steps=24, neighbours=crossing)
    assert agent.collision.active
    assert actions[0, 0] < -1.0  # brakes at the first detection
    assert agent.collision.crossing is not None and np.allclose(agent.collision.crossing[1], 0.0)
    stop = 17.0 - agent.collision.stop_margin
    assert states[:, 0].max() < stop + 1.0  # stops before the crossing, within tracking slack
    assert states[-1, 3] < 0.2

    crossing.t = 0.0
    plain = MPCAgent(avoidance="none")
    _, _, states_plain = closed_loop(plain, [0.0, 0.0, 0.0, 10.0], "straight", steps=25, neighbours=crossing)
    assert states_plain[-1, 0] > 20.0  # would have driven through

    # act_with_speed: the caller's lower speed is tracked, the logic never raises it
    agent.reset("ego")
    obs = observation([0.0, 0.0, 0.0, 5.0], route_from(0.0, 0.0, 0.0))
    agent.act_with_speed(obs, 4.0)
    # from 5 m/s down to the caller's 4 m/s at the 5 m/s^2 input bound, then 4
    assert np.allclose(agent.last_v_ref, np.maximum(4.0, 5.0 - 0.5 * np.arange(17)))


def test_conflict_memory_lasts_ten_steps_and_reset_clears_it():
    agent = MPCAgent(avoidance="cautious")
    agent.reset("ego")
    nb = np.zeros((9, 6))
    nb[0] = [1.0, 20.0, -20.0, 0.0, 10.0, np.pi / 2]
    route = route_from(0.0, 0.0, 0.0)
    agent.act(observation([0.0, 0.0, 0.0, 10.0], route, nb))
    # the zone entry: 3 m short of the other's path (d_min = 3.5 m, waypoints 1 m apart)
    assert agent.collision.active and agent.collision.s_cross == pytest.approx(17.0)
    for _ in range(10):
        agent.act(observation([0.0, 0.0, 0.0, 10.0], route))
        assert agent.collision.active  # remembered
    agent.act(observation([0.0, 0.0, 0.0, 10.0], route))
    assert not agent.collision.active
    agent.act(observation([0.0, 0.0, 0.0, 10.0], route, nb))
    agent.reset("ego")
    assert not agent.collision.active and agent.last_plan is None


def test_commit_rule_drives_through_unless_the_car_is_on_the_route():
    ca = CollisionAvoidance()
    route = route_from(0.0, 0.0, 0.0)
    state = np.array([0.0, 0.0, 0.0, 10.0])  # 10 m to stop at full braking
    # A car crossing x = 11 upwards, there when the ego is: zone entry x = 8, which the ego
    # cannot stop 3.5 m before. A conflict, but braking would stop the ego in its path.
    nb = np.zeros((9, 6))
    nb[0] = [1.0, 11.0, -11.0, 0.0, 10.0, np.pi / 2]
    assert not ca.update(state, route, nb, v_cruise=10.0)
    assert ca.last_conflicts.is_conflict[0] and ca.last_conflicts.s[0] == pytest.approx(8.0)
    # The same crossing 20 m further on is far enough to stop before: it triggers.
    ca.reset()
    nb[0, 1] = 31.0
    nb[0, 2] = -31.0
    assert ca.update(state, route, nb, v_cruise=10.0) and ca.s_cross == pytest.approx(28.0)
    # A car standing on the route 11 m ahead: no driving through it, brake whatever the distance.
    ca.reset()
    nb[0] = [1.0, 11.0, 0.0, 0.0, 0.0, 0.0]
    assert ca.update(state, route, nb, v_cruise=10.0) and ca.s_cross == pytest.approx(8.0)
    v, w_v = ca.reference_speed(10.0, 10.0, N + 1, 0.1)
    assert w_v == 100.0 and v[0] == 10.0 and np.all(np.diff(v) < 0)


def test_factory_validates_options():
    a = make_mpc(None, None, v_ref=8.0, avoidance="none")
    assert isinstance(a, MPCAgent) and a.v_ref == 8.0
    with pytest.raises(TypeError, match="v_ref"):
        make_mpc(None, None, vref=8.0)
    with pytest.raises(ValueError, match="method"):
        make_mpc(None, None, method="newton")


def test_problem_is_built_once():
    assert build_problem() is build_problem()
    assert MPCController().problem is MPCController().problem


def test_skipped_outputs_change_nothing_the_controller_reads():
    """IPOPT is built without the parameter multipliers (``calc_lam_p = False``): the
    outputs the controller uses (x, lam_x, lam_g) and the status are the same to the bit as
    with CasADi's defaults, warm start after warm start."""
    from mabench.agents.mpc import problem as P

    fast = MPCController()
    opts = P.ipopt_options(100, 1e-6, "exact", True)
    assert opts.pop("calc_lam_p") is False
    full = MPCController()
    full.problem = P.make_problem(opts)
    assert_same_closed_loop(fast, full)
    assert np.isnan(fast._call.outputs["lam_p"]).all() and np.isfinite(full._call.outputs["lam_p"]).all()


def test_mumps_without_scaling_finds_the_same_solutions():
    """MUMPS's automatic scaling and permutation are switched off (speed): against IPOPT's
    defaults the closed loop gives the same statuses, iteration counts and failures, and
    inputs and warm starts within 1e-10."""
    from mabench.agents.mpc import problem as P

    fast = MPCController()
    opts = P.ipopt_options(100, 1e-6, "exact", True)
    assert opts.pop("ipopt.mumps_scaling") == 0 and opts.pop("ipopt.mumps_permuting_scaling") == 0
    scaled = MPCController()
    scaled.problem = P.make_problem(opts)
    route = route_from(0.0, 0.0, 0.0, radius=25.0)
    state = np.array([0.0, 0.4, 0.05, 6.0])
    for k in range(12):
        v_ref = 10.0 if k < 6 else 2.0
        a, b = fast.track(state, route, v_ref), scaled.track(state, route, v_ref)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
        for name in ("_z", "_lam_x", "_lam_g"):
            np.testing.assert_allclose(getattr(fast, name), getattr(scaled, name), rtol=0, atol=1e-10)
        assert fast.last_status == scaled.last_status == "Solve_Succeeded"
        assert fast._call.stats()["iter_count"] == scaled._call.stats()["iter_count"]
        state = simulate(state, b)
    assert fast.solver_failures == scaled.solver_failures == 0


def side_by_side_on_a_curve(a, b, steps, v_ref_at):
    """Drive MPC agents ``a`` and ``b`` on the same observations along a 25 m left curve at the
    reference speed ``v_ref_at(k)`` (the car applies ``b``'s inputs). Yields (k, speed at the
    step, a's input, b's input)."""
    a.reset("ego")
    b.reset("ego")
    r = 25.0
    state = np.array([0.0, 0.4, 0.05, 6.0])
    for k in range(steps):
        ang = np.arctan2(state[0], r - state[1])
        obs = observation(state, route_from(r * np.sin(ang), r - r * np.cos(ang), ang, radius=r))
        u_a, u_b = a.act_with_speed(obs, v_ref_at(k)), b.act_with_speed(obs, v_ref_at(k))
        yield k, state[3], u_a, u_b
        state = simulate(state, u_b)


def test_near_optimal_warm_start_matches_the_centred_one_in_fewer_iterations():
    """The warm start moves the shifted solution off its bounds by only 1e-8 and keeps the
    barrier at 1e-8 (speed). Against the centred settings used before (pushes and mu_init
    1e-3, adaptive barrier), through a curve: drive, brake to a stop, stand, pull away. Every
    solve succeeds and the inputs agree within 1e-3. Standing (speed at its bound 0) ours needs
    fewer iterations at every step, and fewer in total, although more right after the
    reference speed changes (10 -> 0 -> 8 m/s), where the centred start recovers faster."""
    from mabench.agents.mpc import problem as P

    ours, centred = MPCAgent(), MPCAgent()
    centred.controller.problem = P.make_problem({**P.ipopt_options(100, 1e-6, "exact", True), **P.CENTRED_WARM_START})
    total = {"ours": 0, "centred": 0}
    speeds = lambda k: 10.0 if k < 10 else (0.0 if k < 40 else 8.0)  # noqa: E731
    for k, v, a, b in side_by_side_on_a_curve(ours, centred, 55, speeds):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3)
        assert ours.controller.last_status == centred.controller.last_status == "Solve_Succeeded"
        i_ours, i_centred = (x.controller._call.stats()["iter_count"] for x in (ours, centred))
        total["ours"] += i_ours
        total["centred"] += i_centred
        if 32 <= k < 40:  # standing still, waiting
            assert abs(v) < 0.01 and i_ours < i_centred, (k, i_ours, i_centred)
    assert ours.solver_failures == centred.solver_failures == 0
    assert total["ours"] < total["centred"], total


def test_cold_start_after_a_jump_finds_the_same_solutions_in_fewer_iterations():
    """``cold_start_jump``: a jump of the reference speed larger than it starts the solve cold,
    a steady or slowly moving reference keeps the warm start. Along a curve with v_ref drawn
    afresh every step (as an untrained MPC-RL policy does), then held: the inputs agree with the
    always-warm MPC's within 1e-3, only the jumps start cold, and the jumps take fewer iterations
    in total."""
    rng = np.random.default_rng(3)
    draws = rng.uniform(0.0, 15.0, 30)
    speeds = lambda k: float(draws[k]) if k < 30 else 8.0 + 0.02 * k  # noqa: E731  jumps, then smooth
    warm, switch = MPCAgent(), MPCAgent(cold_start_jump=1.0)
    iters = {"warm": 0, "switch": 0}
    for k, _, a, b in side_by_side_on_a_curve(warm, switch, 45, speeds):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-3)
        if 0 < k < 30:
            iters["warm"] += warm.controller._call.stats()["iter_count"]
            iters["switch"] += switch.controller._call.stats()["iter_count"]
    jumps = sum(abs(speeds(k) - speeds(k - 1)) > 1.0 for k in range(1, 45))
    assert 20 < jumps < 30
    assert switch.controller.cold_starts == jumps
    assert iters["switch"] < iters["warm"], iters
    assert warm.controller.cold_starts == 0 and warm.solver_failures == switch.solver_failures == 0
    with pytest.raises(ValueError, match="cold_start_jump must be a finite speed >= 0"):
        make_mpc(cold_start_jump=-1.0)
    with pytest.raises(ValueError, match="cold_start_jump"):
        make_mpc(cold_start_jump="fast")


def test_fast_step_computation_finds_the_same_solutions():
    """IPOPT trusts MUMPS's step (no residual check, no iterative refinement; speed): against
    IPOPT's default the closed loop gives the same statuses and iteration counts, and inputs
    within 1e-6."""
    from mabench.agents.mpc import problem as P

    fast, checked = MPCAgent(), MPCAgent()
    opts = P.ipopt_options(100, 1e-6, "exact", True)
    assert opts["ipopt.fast_step_computation"] == "yes"
    checked.controller.problem = P.make_problem({**opts, "ipopt.fast_step_computation": "no"})
    speeds = lambda k: 10.0 if k < 10 else (0.0 if k < 30 else 8.0)  # noqa: E731
    for k, _, a, b in side_by_side_on_a_curve(fast, checked, 40, speeds):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
        assert fast.controller.last_status == checked.controller.last_status == "Solve_Succeeded"
        assert fast.controller._call.stats()["iter_count"] == checked.controller._call.stats()["iter_count"], k
    assert fast.solver_failures == checked.solver_failures == 0


class _InterruptedSolver(_FailingSolver):
    """A solve stopped by Ctrl-C: CasADi stops IPOPT and reports it as a failed solve."""

    def __call__(self, **kwargs):
        raise RuntimeError(
            ".../casadi/core/function.cpp: Error in Function::call for 'mpc' [IpoptInterface]: nlpsol process failed"
        )

    def stats(self):
        return {"success": False, "return_status": "User_Requested_Stop"}


def _with_solver(solver_class):
    """An MPC agent whose NLP solver is wrapped in ``solver_class``, and an observation to act on."""
    agent = MPCAgent()
    agent.reset("ego")
    real = agent.controller.problem
    agent.controller.problem = dataclasses.replace(real, solver=solver_class(real.solver))
    return agent, observation(np.array([0.0, 0.2, 0.0, 8.0]), route_from(0.0, 0.0, 0.0))


def test_an_interrupt_during_a_solve_reaches_python():
    agent, obs = _with_solver(_InterruptedSolver)
    with pytest.raises(KeyboardInterrupt):
        agent.act(obs)


def test_cost_is_eq_6_with_the_published_weights():
    """The NLP's cost on random states, inputs and reference against eq. (6) written out in NumPy
    with its numbers: 10 (4 e_perp^2 + 2 e_par^2 + w_v dv^2 + 0.5 e_theta^2) + 0.01 |u|^2 +
    0.01 |u_k - u_{k-1}|^2 per stage (u_{-1} the previous input); 100 (dx^2 + dy^2 + 20 dv^2 +
    dtheta^2) at the end."""
    import casadi as ca

    from mabench.agents.mpc.problem import _cost_terms, pack_params

    rng = np.random.default_rng(3)
    X = rng.normal(size=(4, N + 1)) * [[5.0], [5.0], [3.0], [4.0]]
    U = rng.normal(size=(2, N))
    ref = rng.normal(size=(N + 1, 4)) * [5.0, 5.0, 3.0, 4.0]
    w_v, u_prev = 100.0, np.array([0.3, -0.2])
    p = pack_params(X[:, 0], ref, w_v, u_prev)
    got = float(_cost_terms(ca.DM(X), ca.DM(U), ca.DM(p)))

    def wrap(a):
        return np.arctan2(np.sin(a), np.cos(a))

    want = 0.0
    for k in range(N):
        dx, dy = X[0, k] - ref[k, 0], X[1, k] - ref[k, 1]
        t = np.array([np.cos(ref[k, 2]), np.sin(ref[k, 2])])
        e_par, e_perp = dx * t[0] + dy * t[1], -dx * t[1] + dy * t[0]
        dv, e_th = X[3, k] - ref[k, 3], wrap(X[2, k] - ref[k, 2])
        want += 10.0 * (4.0 * e_perp**2 + 2.0 * e_par**2 + w_v * dv**2 + 0.5 * e_th**2)
        du = U[:, k] - (u_prev if k == 0 else U[:, k - 1])
        want += 0.01 * np.sum(U[:, k] ** 2) + 0.01 * np.sum(du**2)
    e = X[:, N] - ref[N]
    want += 100.0 * (e[0] ** 2 + e[1] ** 2 + 20.0 * e[3] ** 2 + wrap(e[2]) ** 2)
    assert got == pytest.approx(want, rel=1e-12)


class _SwallowedInterruptSolver(_InterruptedSolver):
    """CasADi catches the KeyboardInterrupt of mabench's signal handler inside the solve and returns a
    failed solve ("NonIpopt_Exception_Thrown"), raising nothing."""

    def __call__(self, **kwargs):
        from mabench import _signals

        _signals._received += 1  # what the handler counts before it raises
        return self.real(**kwargs)

    def stats(self):
        return {"success": False, "return_status": "NonIpopt_Exception_Thrown"}


def test_an_interrupt_that_casadi_swallows_still_stops_the_episode(monkeypatch):
    from mabench import _signals

    monkeypatch.setattr(_signals, "_received", 0)
    agent, obs = _with_solver(_SwallowedInterruptSolver)
    with pytest.raises(KeyboardInterrupt):
        agent.act(obs)
    assert agent.controller.solver_failures == 0  # not counted as a failed solve


def test_the_command_line_handlers_count_each_interruption():
    import os
    import signal

    from mabench import _signals

    before = _signals.received()
    # as in a terminal: a background job (`pytest &`) starts with SIGINT ignored, and that stays ignored
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with _signals.interrupt_on_termination():
            for sig in (signal.SIGTERM, signal.SIGINT):
                with pytest.raises(KeyboardInterrupt, match=f"stopped by {sig.name}"):
                    os.kill(os.getpid(), sig)
                    signal.sigtimedwait([], 0.5)  # let the handler run here
        assert _signals.received() == before + 2
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_signal_the_process_was_told_to_ignore_stays_ignored():
    import signal

    from mabench import _signals

    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)  # as under nohup
    try:
        with _signals.interrupt_on_termination():
            assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
            assert signal.getsignal(signal.SIGTERM) is _signals._interrupt
    finally:
        signal.signal(signal.SIGHUP, previous)
