"""The MPC's nonlinear program, built once as a parametric CasADi/IPOPT solver.

Paper Section III-A.2: cost eq. (6), dynamics constraint eq. (5) (``x_{k+1} = f_d(x_k, u_k)``,
from ``model``), input bounds; speed bounds from the published code. Weights are the
published code's numbers (paper Section III-A and its hyper-parameter table):

    stage k = 0..N-1:  10 (4 e_perp^2 + 2 e_par^2 + w_v (v - v_ref)^2 + 0.5 e_theta^2)
                       + 0.01 (a_k^2 + delta_k^2) + 0.01 |u_k - u_{k-1}|^2   (u_{-1} = u_prev)
    terminal:          100 ((dx^2 + dy^2) + 20 dv^2 + dtheta^2)

The position error is split into along-path (``e_par``) and perpendicular (``e_perp``) parts
by the reference tangent ``(cos theta_ref, sin theta_ref)``; heading errors are wrapped with
``atan2(sin, cos)`` so that a reference at +pi and a car at -pi agree (the published code
subtracts raw angles, which makes the car spin near +-pi). The input-rate term starts from the
previously applied input, so the first move is smooth too (the published code sums only
k = 0..N-2).

Parameters ``p`` (``N_P = 4 + 4 (N + 1) + 1 + 2``): initial state x0 (4), reference
[x, y, theta, v] for k = 0..N (row by row), w_v, previous input u_prev (2).

Two transcriptions (``shooting``):
- ``"multiple"`` (default): decision ``z = [u_0..u_{N-1}, x_1..x_N]``, dynamics as equality
  constraints, speed bounds as simple bounds on x. Sparse, well conditioned, and it warm-starts
  from a shifted state trajectory.
- ``"single"``: decision ``z = [u_0..u_{N-1}]``, states by recursion; speed bounds become
  the linear constraints ``0 <= v_0 + Ts sum a <= 30``. Fewer variables, dense Hessian.
Benchmarks (``benchmarks/bench_mpc.py``) decide the default, not taste: multiple shooting is
the faster per solve (docs/decisions.md, "Solver settings").

Two NLP methods (``method``):
- ``"ipopt"`` (default; the paper's solver): interior point, exact Hessian, MUMPS, whose
  set-up and analysis are redone every call.
- ``"sqp"`` (faster, opt-in): CasADi's ``sqpmethod`` with the active-set QP solver ``qrqp``,
  exact Hessian. Same optimum (tests check it), faster per step because a warm-started SQP
  needs a few cheap QP iterations and has almost no per-call set-up.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .model import A_MAX, DELTA_MAX, V_MAX, V_MIN, N, f_d, rollout

__all__ = [
    "MPCProblem",
    "build_problem",
    "make_problem",
    "ipopt_options",
    "CENTRED_WARM_START",
    "N_P",
    "pack_params",
    "SHOOTINGS",
    "METHODS",
]

N_P = 4 + 4 * (N + 1) + 1 + 2  #: parameters of the default horizon N


def n_params(horizon: int) -> int:
    """Length of the parameter vector of an MPC with ``horizon`` steps."""
    return 4 + 4 * (horizon + 1) + 1 + 2


SHOOTINGS = ("multiple", "single")
METHODS = ("ipopt", "sqp")

# Cost weights (the published code), eq. (6).
Q_STAGE = 10.0
Q_PERP, Q_PAR, Q_THETA = 4.0, 2.0, 0.5
R_U, R_DU = 0.01, 0.01
Q_TERM = 100.0
Q_TERM_V = 20.0


def _wrap(a):
    """Angle wrapped to (-pi, pi], smooth away from +-pi (CasADi or NumPy)."""
    return ca.atan2(ca.sin(a), ca.cos(a))


def pack_params(x0: np.ndarray, ref: np.ndarray, w_v: float, u_prev: np.ndarray) -> np.ndarray:
    """Parameter vector: x0 (4,), ref (H + 1, 4) [x, y, theta, v], w_v, u_prev (2,); the
    horizon H is the reference's length - 1."""
    ref = np.asarray(ref, dtype=float)
    p = np.empty(n_params(len(ref) - 1))
    p[:4] = x0
    p[4 : 4 + ref.size] = ref.reshape(-1)
    p[-3] = w_v
    p[-2:] = u_prev
    return p


@dataclass(frozen=True)
class MPCProblem:
    """A built solver and the layout of its decision vector.

    ``solver(x0=z0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, lam_x0=..., lam_g0=...)``;
    ``inputs(z)`` -> (N, 2), ``states(z, x0)`` -> (N + 1, 4).
    """

    solver: ca.Function
    method: str
    shooting: str
    n_z: int
    n_g: int
    lbx: np.ndarray
    ubx: np.ndarray
    lbg: np.ndarray
    ubg: np.ndarray
    states_fn: ca.Function  # (z, p) -> (4, H + 1) predicted states
    raises_on_failure: bool = False  # built with error_on_fail: a call that returns succeeded
    horizon: int = N  #: steps H of the prediction horizon

    def inputs(self, z: np.ndarray) -> np.ndarray:
        h = self.horizon
        return np.asarray(z[: 2 * h]).reshape(h, 2)

    def states(self, z: np.ndarray, p: np.ndarray) -> np.ndarray:
        h = self.horizon
        if self.shooting == "multiple":
            xs = np.empty((h + 1, 4))
            xs[0] = p[:4]
            xs[1:] = np.asarray(z[2 * h :]).reshape(h, 4)
            return xs
        return np.asarray(self.states_fn(z, p)).T

    def initial_guess(self, x0: np.ndarray, us: np.ndarray, xs: np.ndarray | None = None) -> np.ndarray:
        """Decision vector for inputs ``us`` (N, 2) and (multiple shooting) states ``xs`` (N+1, 4)."""
        if self.shooting == "single":
            return np.asarray(us, dtype=float).reshape(-1).copy()
        if xs is None:
            xs = rollout(x0, us)
        return np.concatenate([np.asarray(us, dtype=float).reshape(-1), np.asarray(xs)[1:].reshape(-1)])


def _cost_terms(X, U, p, horizon: int = N):
    """Eq. (6) over states X (4, H+1) and inputs U (2, H), parameters p."""
    N = horizon  # the paper's symbol
    ref = ca.reshape(p[4 : 4 + 4 * (N + 1)], 4, N + 1)  # column k = [x, y, theta, v]_ref,k
    w_v = p[-3]
    u_prev = p[-2:]
    J = 0
    for k in range(N):
        x, r = X[:, k], ref[:, k]
        tx, ty = ca.cos(r[2]), ca.sin(r[2])  # reference tangent
        dx, dy = x[0] - r[0], x[1] - r[1]
        e_par = dx * tx + dy * ty
        e_perp = -dx * ty + dy * tx
        e_th = _wrap(x[2] - r[2])
        J += Q_STAGE * (Q_PERP * e_perp**2 + Q_PAR * e_par**2 + w_v * (x[3] - r[3]) ** 2 + Q_THETA * e_th**2)
        u = U[:, k]
        du = u - (u_prev if k == 0 else U[:, k - 1])
        J += R_U * ca.sumsqr(u) + R_DU * ca.sumsqr(du)
    e = X[:, N] - ref[:, N]
    J += Q_TERM * (e[0] ** 2 + e[1] ** 2 + Q_TERM_V * e[3] ** 2 + _wrap(e[2]) ** 2)
    return J


def ipopt_options(max_iter: int, tol: float, hessian: str, warm_start: bool) -> dict:
    """IPOPT options; the warm-start and barrier settings were chosen by measured iteration
    counts and solve times on recorded solves (``benchmarks/bench_ipopt.py``)."""
    opts = {
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "print_time": False,
        # A failure raises from the call (and is handled by the controller): a success then
        # needs no stats() read.
        "error_on_fail": True,
        # The parameter multipliers, which the controller never reads (it uses x, lam_x and
        # lam_g): not computing them saves time and changes no other output (tests/test_mpc.py
        # compares them bit for bit).
        "calc_lam_p": False,
        "ipopt.max_iter": max_iter,
        "ipopt.tol": tol,
        "ipopt.hessian_approximation": hessian,
        # The NLP is small and well scaled (weights ~1-100): gradient-based scaling only adds work.
        "ipopt.nlp_scaling_method": "none",
        # Adaptive barrier for cold starts (warm starts override it, below).
        "ipopt.mu_strategy": "adaptive",
        # MUMPS's automatic matrix scaling and permutation add work that this small, well-scaled
        # KKT system does not need (measured on recorded solves: docs/decisions.md, "Solver
        # settings"; tests/test_mpc.py compares closed loops).
        "ipopt.mumps_scaling": 0,
        "ipopt.mumps_permuting_scaling": 0,
        # Trust MUMPS's solution of the KKT system: no residuals and no iterative refinement
        # per step (docs/decisions.md, "Solver settings"; tests/test_mpc.py compares closed loops).
        "ipopt.fast_step_computation": "yes",
    }
    if warm_start:
        # Start at the given primal and dual values, moved off their bounds by at most 1e-8,
        # with the barrier parameter already at 1e-8 (monotone: no barrier continuation): the
        # shifted previous solution is nearly optimal, there is nothing to re-centre (fewer
        # iterations than CENTRED_WARM_START on recorded solves: docs/decisions.md, "Solver
        # settings"). Right after a jump of the reference speed it needs more iterations than
        # the centred start (tests/test_mpc.py compares both).
        opts.update(
            {
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-8,
                "ipopt.warm_start_slack_bound_push": 1e-8,
                "ipopt.warm_start_mult_bound_push": 1e-8,
                "ipopt.mu_init": 1e-8,
                "ipopt.mu_strategy": "monotone",
            }
        )
    return opts


#: The warm-start settings used before the near-optimal ones above (kept to compare against,
#: in tests/test_mpc.py and the benchmarks): the guess pushed 1e-3 into the interior, the
#: barrier restarted at 1e-3, adaptive barrier update.
CENTRED_WARM_START = {
    "ipopt.warm_start_bound_push": 1e-3,
    "ipopt.warm_start_slack_bound_push": 1e-3,
    "ipopt.warm_start_mult_bound_push": 1e-3,
    "ipopt.mu_init": 1e-3,
    "ipopt.mu_strategy": "adaptive",
}


def sqp_options(max_iter: int, tol: float) -> dict:
    """``sqpmethod`` + ``qrqp`` options (exact Hessian, silent, never raises)."""
    return {
        "qpsol": "qrqp",
        "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
        "print_header": False,
        "print_iteration": False,
        "print_status": False,
        "print_time": False,
        "max_iter": max_iter,
        "tol_pr": tol,
        "tol_du": tol,
        "error_on_fail": True,  # as IPOPT's (the QP's failures are the method's to handle)
    }


@functools.cache
def build_problem(
    method: str = "ipopt",
    shooting: str = "multiple",
    hessian: str = "exact",
    max_iter: int = 100,
    tol: float = 1e-6,
    warm_start: bool = True,
    jit: bool = False,
    horizon: int = N,
) -> MPCProblem:
    """Build (once per option set, cached per process) the parametric MPC solver.

    ``horizon``: prediction steps H (the paper's N = 16; the published ablations use 4, 8, 24).

    Args:
        method: ``"ipopt"`` or ``"sqp"`` (see module docstring).
        shooting: ``"multiple"`` or ``"single"`` (see module docstring).
        hessian: IPOPT ``hessian_approximation``: ``"exact"`` or ``"limited-memory"``
            (limited-memory needs >100 iterations on this NLP: measured, not recommended).
        max_iter: IPOPT iteration limit.
        tol: IPOPT convergence tolerance.
        warm_start: set IPOPT's warm-start options (use the given multipliers).
        jit: compile the NLP functions to C with the system compiler (faster evaluation,
            ~1-2 s build); off by default.
    """
    if hessian not in ("exact", "limited-memory"):
        raise ValueError(f"hessian must be 'exact' or 'limited-memory', got {hessian!r}")
    opts = ipopt_options(max_iter, tol, hessian, warm_start) if method == "ipopt" else sqp_options(max_iter, tol)
    return make_problem(opts, method, shooting, jit, horizon)


def make_problem(
    opts: dict, method: str = "ipopt", shooting: str = "multiple", jit: bool = False, horizon: int = N
) -> MPCProblem:
    """Build the MPC solver with the given solver options (not cached): ``build_problem``'s
    work, and the way to compare an option change, e.g. ``ipopt_options(...)`` edited."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if shooting not in SHOOTINGS:
        raise ValueError(f"shooting must be one of {SHOOTINGS}, got {shooting!r}")
    if not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be a positive number of steps, got {horizon!r}")
    N = horizon  # the paper's symbol
    p = ca.SX.sym("p", n_params(N))
    x0 = p[:4]
    U = ca.SX.sym("U", 2, N)
    lb_u = np.tile([-A_MAX, -DELTA_MAX], N)
    ub_u = np.tile([A_MAX, DELTA_MAX], N)
    if shooting == "multiple":
        Xn = ca.SX.sym("X", 4, N)
        X = ca.horzcat(x0, Xn)
        g = ca.vertcat(*[Xn[:, k] - f_d(X[:, k], U[:, k]) for k in range(N)])  # eq. (5)
        z = ca.vertcat(ca.vec(U), ca.vec(Xn))
        lb_x = np.tile([-np.inf, -np.inf, -np.inf, V_MIN], N)
        ub_x = np.tile([np.inf, np.inf, np.inf, V_MAX], N)
        lbx, ubx = np.concatenate([lb_u, lb_x]), np.concatenate([ub_u, ub_x])
        lbg = ubg = np.zeros(4 * N)
    else:
        cols = [x0]
        for k in range(N):
            cols.append(f_d(cols[-1], U[:, k]))
        X = ca.horzcat(*cols)
        z = ca.vec(U)
        g = X[3, 1:].T  # speeds v_1..v_N (linear in a)
        lbx, ubx = lb_u, ub_u
        lbg, ubg = np.full(N, V_MIN), np.full(N, V_MAX)
    J = _cost_terms(X, U, p, N)
    opts = dict(opts)
    if jit:
        opts.update({"jit": True, "compiler": "shell", "jit_options": {"flags": ["-O2"], "verbose": False}})
    solver = ca.nlpsol("mpc", method if method == "ipopt" else "sqpmethod", {"x": z, "p": p, "f": J, "g": g}, opts)
    states_fn = ca.Function("mpc_states", [z, p], [X])
    return MPCProblem(
        solver,
        method,
        shooting,
        int(z.numel()),
        int(g.numel()),
        lbx,
        ubx,
        np.asarray(lbg, float),
        np.asarray(ubg, float),
        states_fn,
        bool(opts.get("error_on_fail", False)),
        N,
    )
