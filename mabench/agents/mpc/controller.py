"""Receding-horizon controller around the MPC problem: reference, warm start, fallback.

``MPCController`` owns one built solver (``problem.build_problem``, shared between
controllers with the same options), turns a route and a reference-speed profile into the
(N + 1, 4) reference of eq. (6), solves, and returns the first input (receding horizon).
It never raises on a solver failure: it applies the next input of the previous plan (or
brakes) and counts the failure.
"""

from __future__ import annotations

import time
from typing import Any

import casadi as ca
import numpy as np

from mabench import _signals
from mabench._jit import njit
from mabench.conflicts import _arc_length, arc_length

from .model import A_MAX, DELTA_MAX, TS, V_MAX, V_MIN, N, f_d_numpy
from .problem import MPCProblem, build_problem, pack_params

__all__ = ["MPCController", "BufferedSolver", "project_on_path", "sample_reference"]

BRAKE = np.array([-A_MAX, 0.0])
U_LOW, U_HIGH = np.array([-A_MAX, -DELTA_MAX]), np.array([A_MAX, DELTA_MAX])  # input bounds


class BufferedSolver:
    """One CasADi ``nlpsol`` evaluated through its ``Function.buffer()``: inputs and outputs
    live in NumPy arrays that CasADi reads and writes in place.

    ``solver(**kwargs)`` converts every NumPy argument to a ``DM`` and every result back, a
    large share of a warm-started IPOPT call (docs/decisions.md, "Solver settings"). The
    buffer skips all of it; the numbers are the same to the bit (a test checks it). Each instance checks out its own solver memory, so its ``stats()`` are its
    own calls' statistics even when several controllers share one built problem.

    ``raises_on_failure``: the solver was built with ``error_on_fail`` (``MPCProblem`` says so),
    so a call that returns succeeded and a failed one raised.
    """

    def __init__(self, solver, raises_on_failure: bool = False) -> None:
        self.solver = solver
        self.raises_on_failure = bool(raises_on_failure)
        self._buffer, self._eval = solver.buffer()
        self.names_in = [solver.name_in(i) for i in range(solver.n_in())]
        self.inputs = {}
        for i, name in enumerate(self.names_in):
            if not solver.sparsity_in(i).is_dense():
                raise ValueError(f"BufferedSolver needs dense inputs; {name!r} is sparse")
            self.inputs[name] = np.zeros(solver.nnz_in(i))
            self._buffer.set_arg(i, memoryview(self.inputs[name]))  # type: ignore[arg-type]  # numpy types __buffer__ for Python 3.12+ only
        self._defaults = {name: float(solver.default_in(i)) for i, name in enumerate(self.names_in)}
        self.outputs = {}
        for i in range(solver.n_out()):
            name = solver.name_out(i)
            self.outputs[name] = np.zeros(solver.nnz_out(i))
            self._buffer.set_res(i, memoryview(self.outputs[name]))  # type: ignore[arg-type]  # as set_arg above

    def __call__(self, **kwargs) -> dict[str, np.ndarray]:
        """As ``solver(**kwargs)``; inputs not given take the solver's defaults. Returns the
        output arrays themselves (overwritten by the next call: copy what you keep)."""
        unknown = kwargs.keys() - self.inputs.keys()
        if unknown:
            raise KeyError(f"unknown solver inputs {sorted(unknown)}; expected some of {self.names_in}")
        for name, arr in self.inputs.items():
            value = kwargs.get(name)
            if value is None:
                arr.fill(self._defaults[name])
            else:
                arr[:] = np.asarray(value, dtype=float).reshape(-1)
        self._eval()
        return self.outputs

    def stats(self) -> dict:
        """Statistics of this buffer's last call (``Function.stats`` of its memory)."""
        return self._buffer.stats()


def project_on_path(path: np.ndarray, point: np.ndarray, s_path: np.ndarray | None = None) -> float:
    """Arc length [m] of the orthogonal projection of ``point`` (2,) on polyline ``path`` (K, >=2)."""
    xy = np.ascontiguousarray(np.asarray(path, dtype=float)[:, :2])
    if s_path is None:
        s_path = arc_length(xy)
    point = np.asarray(point, dtype=float)
    return _project(xy, float(point[0]), float(point[1]), np.ascontiguousarray(s_path, dtype=float))


def sample_reference(route: np.ndarray, position: np.ndarray, v_ref: np.ndarray, ts: float = TS) -> np.ndarray:
    """The (len(v_ref), 4) reference [x, y, theta, v] along ``route`` from the car's projection.

    Point k sits at arc length ``s_0 + ts * sum_{i<k} v_ref[i]`` (so a zero speed profile
    makes the points collapse at one spot, which is a valid "stop here" reference). Beyond the
    route's end the route is extended straight along its last heading. Headings come from the
    route's heading column (unwrapped before interpolation).

    Args:
        route: (K, 3) waypoints [x, y, heading] [m, m, rad], arc-length ordered.
        position: (>=2,) car position [m].
        v_ref: (n,) reference speeds [m/s], >= 0.
        ts: time between reference points [s].
    """
    route = np.ascontiguousarray(route, dtype=float)
    position = np.asarray(position, dtype=float)
    v_ref = np.ascontiguousarray(v_ref, dtype=float).reshape(-1)
    return _sample_reference(route, float(position[0]), float(position[1]), v_ref, float(ts))


@njit
def _project(xy, px, py, s_path):
    """``project_on_path``'s work: the first closest segment, then the arc length on it."""
    if xy.shape[0] < 2:
        return 0.0
    best, best_r2, best_t, best_len2 = 0, np.inf, 0.0, 0.0
    for i in range(xy.shape[0] - 1):
        dx, dy = xy[i + 1, 0] - xy[i, 0], xy[i + 1, 1] - xy[i, 1]
        len2 = dx * dx + dy * dy
        wx, wy = px - xy[i, 0], py - xy[i, 1]
        t = min(max((wx * dx + wy * dy) / max(len2, 1e-12), 0.0), 1.0)
        rx, ry = wx - t * dx, wy - t * dy
        r2 = rx * rx + ry * ry
        if r2 < best_r2:
            best, best_r2, best_t, best_len2 = i, r2, t, len2
    return s_path[best] + best_t * np.sqrt(best_len2)


@njit
def _sample_reference(route, px, py, v_ref, ts):
    """``sample_reference``'s work (its doc), compiled; ``route`` (K, 3) C-contiguous.

    Plain loops that give NumPy's results to the bit (``np.unwrap``, ``np.interp``; a test
    compares them): NumPy's own functions take numba ~8 s to compile.
    """
    n, k_len = v_ref.shape[0], route.shape[0]
    xy = np.ascontiguousarray(route[:, :2])
    s_path = _arc_length(xy)
    s0 = _project(xy, px, py, s_path)
    ref = np.empty((n, 4))
    s = np.empty(n)
    acc = 0.0
    for k in range(n):  # s_k = s0 + ts * sum_{i<k} v_i, the speeds floored at 0
        s[k] = s0 + ts * acc
        ref[k, 3] = max(v_ref[k], 0.0)
        acc += ref[k, 3]
    # The route's headings unwrapped (np.unwrap), dropping repeated points (padding at the
    # route's end) so that interpolation is well defined.
    sk, xk, yk, hk = np.empty(k_len), np.empty(k_len), np.empty(k_len), np.empty(k_len)
    sk[0], xk[0], yk[0], hk[0] = s_path[0], xy[0, 0], xy[0, 1], route[0, 2]
    m, correction = 1, 0.0
    for k in range(1, k_len):
        dd = route[k, 2] - route[k - 1, 2]
        ddmod = (dd + np.pi) % (2.0 * np.pi) - np.pi
        if ddmod == -np.pi and dd > 0.0:
            ddmod = np.pi
        if abs(dd) >= np.pi:
            correction += ddmod - dd
        if s_path[k] - s_path[k - 1] > 1e-9:
            sk[m], xk[m], yk[m], hk[m] = s_path[k], xy[k, 0], xy[k, 1], route[k, 2] + correction
            m += 1
    if k_len == 1:
        for k in range(n):
            ref[k, 0] = route[0, 0] + (s[k] - s0) * np.cos(hk[0])
            ref[k, 1] = route[0, 1] + (s[k] - s0) * np.sin(hk[0])
            ref[k, 2] = hk[0]
        return ref
    end = sk[m - 1]
    cos_end, sin_end = np.cos(hk[m - 1]), np.sin(hk[m - 1])
    j = 0
    for k in range(n):
        x = min(s[k], end)
        beyond = max(s[k] - end, 0.0)
        if x >= end:
            ref[k, 0], ref[k, 1], ref[k, 2] = xk[m - 1], yk[m - 1], hk[m - 1]
        elif x < sk[0]:
            ref[k, 0], ref[k, 1], ref[k, 2] = xk[0], yk[0], hk[0]
        else:  # np.interp on [sk[j], sk[j + 1]); x never decreases
            while sk[j + 1] <= x:
                j += 1
            ref[k, 0] = _lerp(x, sk[j], sk[j + 1], xk[j], xk[j + 1])
            ref[k, 1] = _lerp(x, sk[j], sk[j + 1], yk[j], yk[j + 1])
            ref[k, 2] = _lerp(x, sk[j], sk[j + 1], hk[j], hk[j + 1])
        ref[k, 0] += beyond * cos_end
        ref[k, 1] += beyond * sin_end
    return ref


@njit
def _lerp(x, x0, x1, f0, f1):
    """``np.interp``'s value at ``x0 <= x < x1``: the same operations, the same result."""
    if x == x0:
        return f0
    slope = (f1 - f0) / (x1 - x0)
    res = slope * (x - x0) + f0
    if np.isnan(res):
        res = slope * (x - x1) + f1
        if np.isnan(res) and f0 == f1:
            res = f0
    return res


#: solver statuses of a solve stopped by a keyboard interrupt (CasADi's IPOPT interface)
INTERRUPTED = ("User_Requested_Stop",)


def _failure_status(solver, exc: Exception) -> str:
    """The solver's return status when ``exc`` is CasADi's ``error_on_fail`` report of a
    failed solve ("nlpsol process failed"), else the exception's message."""
    status = None
    if solver is not None and "process failed" in str(exc):
        try:
            status = solver.stats().get("return_status")
        except Exception:  # noqa: BLE001 - no statistics to read
            pass
    return str(status) if status else f"exception: {exc}"


class MPCController:
    """Parametric IPOPT MPC with warm starts (paper Section III-A.2).

    Args:
        warm_start: start each solve from the previous solution shifted by one step, primal
            (inputs and states) and dual (``lam_x``, ``lam_g``); off: a cold start from
            zero inputs every step (same optimum, slower).
        method: ``"ipopt"`` (paper, default) or ``"sqp"`` (faster; ``problem.build_problem``).
        shooting: ``"multiple"`` or ``"single"`` (``problem.build_problem``).
        hessian: ``"exact"`` or ``"limited-memory"``.
        max_iter: IPOPT iteration limit.
        tol: IPOPT tolerance.
        jit: compile the NLP to C (``problem.build_problem``).
        horizon: prediction steps H (the paper's N = 16).
        cold_start_jump: [m/s] solve from a cold start (zero inputs, IPOPT's own barrier
            start) when the reference speed moved by more than this at some point of the
            horizon since the last solve (compared one step shifted); None (default): always
            warm. The near-optimal warm start (``problem.ipopt_options``) is fast while the
            reference is continuous, and slow right after a jump: on intersection-hard with
            v_ref drawn afresh every step (an untrained MPC-RL policy) it needed 17.0 IPOPT
            iterations per solve on average (p95 60), a cold start 10.0 and this switch at
            1 m/s 9.0 (docs/decisions.md, "Solver settings"). Same NLP, same tolerance.

    Attributes:
        last_plan: (H + 1, 4) predicted states of the last successful solve (None before).
        last_reference: (N + 1, 4) reference of the last solve.
        solver_failures: number of solves whose IPOPT status was not a success.
        last_status: IPOPT return status string of the last solve.
        last_solve_time: wall-clock seconds of the last ``solve`` call.
    """

    _status: str | None  # last_status; None: still to be read from the stats of _status_of
    _status_of: Any  # the CasADi solver of the last successful solve, until its status is read

    def __init__(
        self,
        warm_start: bool = True,
        method: str = "ipopt",
        shooting: str = "multiple",
        hessian: str = "exact",
        max_iter: int = 100,
        tol: float = 1e-6,
        jit: bool = False,
        horizon: int = N,
        cold_start_jump: float | None = None,
    ) -> None:
        self.warm_start = bool(warm_start)
        self.problem: MPCProblem = build_problem(
            method, shooting, hessian, int(max_iter), float(tol), self.warm_start, bool(jit), int(horizon)
        )
        if cold_start_jump is not None and not (
            isinstance(cold_start_jump, (int, float)) and np.isfinite(cold_start_jump) and cold_start_jump >= 0
        ):
            raise ValueError(f"cold_start_jump must be a finite speed >= 0 m/s or None, got {cold_start_jump!r}")
        self.cold_start_jump = None if cold_start_jump is None else float(cold_start_jump)
        #: the same problem without IPOPT's warm-start options, for the cold starts after a jump
        self.cold_problem: MPCProblem | None = (
            build_problem(method, shooting, hessian, int(max_iter), float(tol), False, bool(jit), int(horizon))
            if self.cold_start_jump is not None and self.warm_start
            else None
        )
        self.cold_starts = 0  # solves started cold because of cold_start_jump, since construction
        self.solver_failures = 0
        self._calls: dict[int, tuple] = {}  # id(solver) -> (solver, its BufferedSolver), made on first use
        self._call: BufferedSolver | None = None  # the one the last solve used
        self.reset()

    def _solver(self, pb: MPCProblem | None = None):
        """The callable that solves ``pb`` (default ``problem``): a :class:`BufferedSolver` around
        its CasADi solver (one per solver, so a swapped ``problem`` gets its own), or the object
        itself if it is not a CasADi ``Function`` (a stand-in, as in the tests)."""
        pb = pb or self.problem
        solver = pb.solver
        if not isinstance(solver, ca.Function):
            return solver
        entry = self._calls.get(id(solver))
        if entry is None or entry[0] is not solver:
            entry = self._calls[id(solver)] = (solver, BufferedSolver(solver, pb.raises_on_failure))
        self._call = entry[1]
        return entry[1]

    def reset(self) -> None:
        """Forget the warm start, the plan and the previous input (new episode)."""
        self.last_plan: np.ndarray | None = None
        self.last_reference: np.ndarray | None = None
        self.last_params: np.ndarray | None = None  # parameter vector of the last solve
        self.last_status = ""
        self.last_solve_time: float = 0.0
        self._u_prev = np.zeros(2)
        self._z: np.ndarray | None = None  # previous optimal decision vector
        self._lam_x: np.ndarray | None = None
        self._lam_g: np.ndarray | None = None
        self._plan_u: np.ndarray | None = None  # (m, 2) remaining inputs of the last good plan

    # -- warm start -------------------------------------------------------------------------
    def _jumped(self, reference: np.ndarray) -> bool:
        """The reference speeds moved by more than ``cold_start_jump`` since the last solve
        (point k now against point k + 1 then); False without a warm start to lose."""
        prev = self.last_reference
        if self.cold_start_jump is None or self.cold_problem is None or self._z is None or prev is None:
            return False
        ref = np.asarray(reference, dtype=float)
        if prev.shape != ref.shape:
            return True
        return bool(np.max(np.abs(ref[:-1, 3] - prev[1:, 3])) > self.cold_start_jump)

    def _shifted_guess(self, x0: np.ndarray, cold: bool = False):
        """Primal/dual initial guess: previous solution shifted one step, or a cold start.

        Shifted: every block (inputs, states, their multipliers, the dynamics' multipliers)
        moves one step earlier and its last step is repeated, except the last state, which is
        the model's prediction from the last state and input.
        """
        pb = self.problem
        if cold or not self.warm_start or self._z is None:
            us = np.zeros((pb.horizon, 2))
            return pb.initial_guess(x0, us), None, None
        z, lam_x, lam_g = self._z, self._lam_x, self._lam_g
        assert lam_x is not None and lam_g is not None  # set (and cleared) together with _z
        nu = 2 * pb.horizon
        z0, lam_x0, lam_g0 = np.empty_like(z), np.empty_like(lam_x), np.empty_like(lam_g)
        for src, dst in ((z, z0), (lam_x, lam_x0)):
            dst[: nu - 2], dst[nu - 2 : nu] = src[2:nu], src[nu - 2 : nu]
        if pb.shooting == "multiple":
            z0[nu:-4] = z[nu + 4 :]
            z0[-4:] = f_d_numpy(z[-4:], z[nu - 2 : nu])
            lam_x0[nu:-4], lam_x0[-4:] = lam_x[nu + 4 :], lam_x[-4:]
            lam_g0[:-4], lam_g0[-4:] = lam_g[4:], lam_g[-4:]
        else:
            lam_g0[:-1], lam_g0[-1] = lam_g[1:], lam_g[-1]
        return z0, lam_x0, lam_g0

    # -- solve ------------------------------------------------------------------------------
    def solve(self, state: np.ndarray, reference: np.ndarray, w_v: float = 1.0) -> np.ndarray:
        """First optimal input [a, delta] (2,) for ``state`` (4,) tracking ``reference`` (N+1, 4).

        Never raises on a solver failure: returns the next input of the previous plan if one
        is left, else full braking with straight wheels, and increments ``solver_failures``.
        """
        t0 = time.perf_counter()
        pb = self.problem
        x0 = np.array(state, dtype=float)
        # The speed bounds hold from x_1 on, and |a| <= 5 moves v by at most 0.5 per step: a
        # measured speed outside [0, 30] (highway-env lets a car reverse) would make the NLP
        # infeasible, so the model starts from the clamped speed.
        x0[3] = min(max(x0[3], V_MIN), V_MAX)
        p = self.last_params = pack_params(x0, reference, w_v, self._u_prev)
        cold = self._jumped(reference)
        z0, lam_x0, lam_g0 = self._shifted_guess(x0, cold)
        args = dict(x0=z0, p=p, lbx=pb.lbx, ubx=pb.ubx, lbg=pb.lbg, ubg=pb.ubg)
        if lam_x0 is not None:
            args.update(lam_x0=lam_x0, lam_g0=lam_g0)
        self.last_reference = np.asarray(reference, dtype=float)
        if cold:
            self.cold_starts += 1
        solver = None
        interruptions = _signals.received()
        try:
            solver = self._solver(self.cold_problem if cold else pb)
            sol = solver(**args)
            if getattr(solver, "raises_on_failure", False):
                ok = True  # returned: a success; its status is read only if asked for
                self._status, self._status_of = None, solver
            else:
                stats = solver.stats()
                ok = bool(stats.get("success", False))
                self.last_status = str(stats.get("return_status", ""))
        except Exception as exc:  # a failed solve, or a CasADi/IPOPT error: never ends the episode
            ok, sol = False, None
            self.last_status = _failure_status(solver, exc)
            if self.last_status in INTERRUPTED or "KeyboardInterrupt" in str(exc):
                # Ctrl-C / SIGINT during the solve: CasADi catches it and stops IPOPT; hand it
                # back to Python instead of counting a solver failure (a training run would
                # otherwise ignore the interrupt)
                raise KeyboardInterrupt from exc
        if _signals.received() != interruptions:  # an interrupt CasADi caught inside the solve
            raise KeyboardInterrupt("stopped during an MPC solve")
        if ok:
            z = np.array(sol["x"], dtype=float).ravel()  # a copy: the buffer is reused
            if not np.all(np.isfinite(z)):
                ok = False
        if ok:
            self._z = z
            self._lam_x = np.array(sol["lam_x"], dtype=float).ravel()
            self._lam_g = np.array(sol["lam_g"], dtype=float).ravel()
            us = pb.inputs(z)
            self.last_plan = pb.states(z, p)
            self._plan_u = us[1:]
            u = us[0]
        else:
            self.solver_failures += 1
            self._z = self._lam_x = self._lam_g = None  # cold start next time
            if self._plan_u is not None and len(self._plan_u):
                u, self._plan_u = self._plan_u[0], self._plan_u[1:]
            else:
                u = BRAKE
            # Never command a speed below 0 (the simulator would reverse).
            u = np.array([max(u[0], -x0[3] / TS), u[1]])
        u = np.minimum(np.maximum(np.asarray(u, dtype=float), U_LOW), U_HIGH)  # np.clip's result
        self._u_prev = u
        self.last_solve_time = time.perf_counter() - t0
        return u.astype(np.float64, copy=True)

    @property
    def last_status(self) -> str:
        if self._status is None:  # the last solve succeeded; its solver has not run since
            self._status = str(self._status_of.stats().get("return_status", ""))
            self._status_of = None
        return self._status

    @last_status.setter
    def last_status(self, value: str) -> None:
        self._status, self._status_of = str(value), None

    def track(self, state: np.ndarray, route: np.ndarray, v_ref: np.ndarray | float, w_v: float = 1.0) -> np.ndarray:
        """Sample the reference from ``route`` at speeds ``v_ref`` (scalar or (N + 1,)) and solve."""
        v = np.broadcast_to(np.asarray(v_ref, dtype=float), (self.problem.horizon + 1,))
        ref = sample_reference(route, state, v, TS)
        return self.solve(state, ref, w_v)
