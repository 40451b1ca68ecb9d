"""Per-step time of the MPC agent against the paper-style anchor, in one run.

Collects ~200 real ego observations by driving ``MPCAgent`` in ``intersection-hard`` (or, if
``mabench.make`` is not available, a synthetic closed loop; the output says which), timing
every ``act`` (collision check + reference + solve) as it drives. It then replays the same
observation sequences through solver variants, and times the anchor -- the published
technique of rebuilding the CasADi graph and IPOPT solver every step
(``/work/shared/bench/paper_style_mpc.py:solve_rebuilt``) -- on the same states and
references. Prints median / mean / p95 [ms] and the ratio anchor median / our median, and the
same ratio with both alternating step by step on one run (``time_alternating``).

    python benchmarks/bench_mpc.py [--anchor PATH] [--steps 200] [--anchor-steps 100]
"""

from __future__ import annotations

import argparse
import importlib.util
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mabench.agents.mpc import MPCAgent  # noqa: E402
from mabench.agents.mpc.controller import sample_reference  # noqa: E402
from mabench.agents.mpc.model import TS, N, f_d_numpy  # noqa: E402


def load_anchor(path: pathlib.Path):
    spec = importlib.util.spec_from_file_location("paper_style_mpc", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.solve_rebuilt


def env_episodes(steps: int, seed: int):
    """Drive MPCAgent in intersection-hard; returns (episodes of observations, act times, outcomes)."""
    import mabench

    if not hasattr(mabench, "make"):
        raise ImportError("mabench.make is not available")
    env = mabench.make("intersection-hard")
    agent = MPCAgent()
    episodes, times, outcomes = [], [], []
    s = seed
    while sum(map(len, episodes)) < steps:
        obs, _ = env.reset(seed=s)
        agent.reset("ego", seed=s)
        episode = []
        while env.agents and sum(map(len, episodes)) + len(episode) < steps:
            o = obs["ego"]
            t0 = time.perf_counter()
            action = agent.act(o)
            times.append(time.perf_counter() - t0)
            episode.append({k: np.array(v, copy=True) for k, v in o.items()})
            obs, _, _, _, _ = env.step({"ego": action})
        episodes.append(episode)
        outcomes.append(getattr(env, "outcomes", {}).get("ego", "running"))
        s += 1
    return episodes, np.array(times), outcomes, agent.solver_failures


def synthetic_episodes(steps: int, seed: int):
    """A closed loop on a straight-then-turning synthetic route with one crossing car."""
    rng = np.random.default_rng(seed)
    agent = MPCAgent()
    agent.reset("ego")
    state = np.array([0.0, 0.3, 0.0, 8.0])
    episode, times = [], []
    cross_x = 40.0
    for t in range(steps):
        s = np.arange(50.0)
        route = np.stack([state[0] + s, np.zeros(50), np.zeros(50)], axis=1)
        nb = np.zeros((9, 6))
        nb[0] = [1.0, cross_x, -30.0 + 9.0 * (t % 60) * TS, 0.0, 9.0, np.pi / 2]
        nb[1:4, 0] = 1.0
        nb[1:4, 1:3] = rng.uniform(-60, 60, (3, 2))
        o = {"state": state.copy(), "route": route, "neighbours": nb, "features": np.zeros(86)}
        t0 = time.perf_counter()
        a = agent.act(o)
        times.append(time.perf_counter() - t0)
        episode.append(o)
        for _ in range(3):
            state = f_d_numpy(state, a, TS / 3)
        if t % 60 == 59:
            cross_x = state[0] + 40.0
    return [episode], np.array(times), ["synthetic"], agent.solver_failures


def replay(episodes, **options):
    """Time act() of a fresh MPCAgent(**options) over the recorded observation sequences."""
    agent = MPCAgent(**options)
    times = []
    for episode in episodes:
        agent.reset("ego")
        for o in episode:
            t0 = time.perf_counter()
            agent.act(o)
            times.append(time.perf_counter() - t0)
    return np.array(times), agent.solver_failures


def with_ipopt_options(changes: dict | None = None, drop: tuple = ()) -> MPCAgent:
    """An MPCAgent whose IPOPT options are ours (``problem.ipopt_options``) with ``changes``
    applied and the options named in ``drop`` removed (back to IPOPT's defaults)."""
    from mabench.agents.mpc import problem as P

    opts = {k: v for k, v in P.ipopt_options(100, 1e-6, "exact", True).items() if k not in drop}
    agent = MPCAgent()
    agent.controller.problem = P.make_problem({**opts, **(changes or {})})  # the controller re-wraps it
    return agent


def replay_interleaved(episodes, agents, rounds: int = 3):
    """Time act() of several agents on the same observations, alternating agent by agent at
    every step (and the order every round), so that the machine's phases hit all alike."""
    times = [[] for _ in agents]
    for r in range(rounds):
        order = list(range(len(agents)))[:: 1 if r % 2 == 0 else -1]
        for episode in episodes:
            for a in agents:
                a.reset("ego")
            for o in episode:
                for i in order:
                    t0 = time.perf_counter()
                    agents[i].act(o)
                    times[i].append(time.perf_counter() - t0)
    return [np.array(t) for t in times]


def anchor_step(solve_rebuilt, o, u):
    """One anchor solve on observation ``o`` (our reference at the nominal 10 m/s), warm-started
    from ``u``; returns the elapsed seconds and the shifted inputs for the next step."""
    ref = sample_reference(o["route"], o["state"], np.full(N + 1, 10.0), TS).T  # (4, N+1)
    t0 = time.perf_counter()
    u = solve_rebuilt(np.asarray(o["state"], dtype=float), ref, u)
    elapsed = time.perf_counter() - t0
    return elapsed, np.hstack([u[:, 1:], u[:, -1:]])


def time_anchor(solve_rebuilt, episodes, n: int):
    """Time the anchor on the same states, with our reference at the nominal 10 m/s."""
    times = []
    for episode in episodes:
        u = np.zeros((2, N))
        for o in episode:
            if len(times) >= n:
                return np.array(times)
            elapsed, u = anchor_step(solve_rebuilt, o, u)
            times.append(elapsed)
    return np.array(times)


def time_alternating(solve_rebuilt, episodes, every: int = 2, **options):
    """Our act (``MPCAgent(**options)``) and the anchor alternating on the same run: an anchor
    solve after every ``every``-th act, so both meet the same machine phase. The anchor's graph
    building evicts our solver's memory from the CPU caches, so our act is slower here than in
    its own loop."""
    agent = MPCAgent(**options)
    ours, anchor = [], []
    for episode in episodes:
        agent.reset("ego")
        u = np.zeros((2, N))
        for i, o in enumerate(episode):
            t0 = time.perf_counter()
            agent.act(o)
            ours.append(time.perf_counter() - t0)
            if i % every == 0:
                elapsed, u = anchor_step(solve_rebuilt, o, u)
                anchor.append(elapsed)
    return np.array(ours), np.array(anchor)


def time_parts(episodes):
    """The parts of act outside the solver, timed alone on the same observations: the conflict
    check (the default rule's ``update``: the published rule) and the reference (``sample_reference``)."""
    agent = MPCAgent(v_ref=10.0)
    check, reference = [], []
    for episode in episodes:
        agent.reset("ego")
        for o in episode:
            state = np.asarray(o["state"], dtype=float)
            route = np.asarray(o["route"], dtype=float)
            t0 = time.perf_counter()
            agent.collision.update(state, route, np.asarray(o["neighbours"], dtype=float), v_cruise=agent.v_ref)
            t1 = time.perf_counter()
            sample_reference(route, state, np.full(N + 1, agent.v_ref), TS)
            t2 = time.perf_counter()
            check.append(t1 - t0)
            reference.append(t2 - t1)
    return np.array(check), np.array(reference)


def ipopt_floor(episodes, calls: int = 300):
    """Where IPOPT's time goes: re-solve one recorded problem from its own converged solution
    with max_iter 0 / 1 / default, and read CasADi's function-evaluation time from stats()."""
    from mabench.agents.mpc.controller import BufferedSolver
    from mabench.agents.mpc.problem import build_problem

    agent = MPCAgent()
    agent.reset("ego")
    for o in episodes[0][: min(20, len(episodes[0]))]:
        agent.act(o)  # a realistic state, reference and warm start
    c = agent.controller
    pb = c.problem
    args = dict(
        x0=c._z, lam_x0=c._lam_x, lam_g0=c._lam_g, p=c.last_params, lbx=pb.lbx, ubx=pb.ubx, lbg=pb.lbg, ubg=pb.ubg
    )
    lines = []
    for max_iter in (0, 1, 100):
        # through the buffer, as the controller calls it (no NumPy <-> DM conversions)
        solver = BufferedSolver(build_problem(max_iter=max_iter).solver if max_iter != 100 else pb.solver)

        def call(solver=solver):
            try:
                solver(**args)
            except RuntimeError:  # error_on_fail: 0 / 1 iterations end "Maximum_Iterations_Exceeded"
                pass

        call()
        before = solver.stats()  # a buffer's memory accumulates its timers: take differences
        ts = []
        for _ in range(calls):
            t0 = time.perf_counter()
            call()
            ts.append(time.perf_counter() - t0)
        st = solver.stats()
        evals = sum(v - before[k] for k, v in st.items() if k.startswith("t_wall_nlp_")) / calls
        lines.append(
            f"  max_iter {max_iter:3d}: {st['iter_count']} iterations, median {np.median(ts) * 1e3:.3f} ms, "
            f"of which NLP function evaluations {evals * 1e3:.3f} ms"
        )
    return lines


def fmt(label: str, t: np.ndarray, extra: str = "") -> str:
    ms = t * 1e3
    return (
        f"{label:44s} median {np.median(ms):6.2f}  mean {np.mean(ms):6.2f}  "
        f"p95 {np.percentile(ms, 95):6.2f}  max {ms.max():7.2f} ms  (n={len(ms)}){extra}"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--anchor",
        type=pathlib.Path,
        default=REPO / ".." / "shared" / "bench" / "paper_style_mpc.py",
        help="path to paper_style_mpc.py (defines solve_rebuilt)",
    )
    parser.add_argument("--steps", type=int, default=200, help="observations to collect")
    parser.add_argument("--anchor-steps", type=int, default=100, help="anchor solves to time")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-variants", action="store_true", help="skip the solver-variant replays")
    args = parser.parse_args(argv)

    try:
        episodes, live, outcomes, failures = env_episodes(args.steps, args.seed)
        source = f"intersection-hard, {len(episodes)} episodes from seed {args.seed}, outcomes {outcomes}"
    except Exception as exc:  # the env is developed in parallel: fall back, and say so
        episodes, live, outcomes, failures = synthetic_episodes(args.steps, args.seed)
        source = f"SYNTHETIC observations (mabench.make unavailable: {type(exc).__name__}: {exc})"
    print(f"observations: {sum(map(len, episodes))} from {source}")
    print(fmt("ours, live act() [ipopt, warm]", live, f"  failures {failures}"))

    ours = live
    if not args.no_variants:
        for label, opts in [
            ("replay [ipopt, warm] (default: published rule)", {}),
            ("replay [ipopt, warm, plus rule] (mpc_plus)", {"avoidance": "plus"}),
            ("replay [ipopt, cold start]", {"warm_start": False}),
            ("replay [ipopt, single shooting]", {"shooting": "single"}),
            ("replay [sqp/qrqp, warm] (opt-in)", {"method": "sqp"}),
            ("replay [ipopt, no collision logic]", {"avoidance": "none"}),
        ]:
            t, f = replay(episodes, **opts)
            print(fmt(label, t, f"  failures {f}"))
            if not opts:
                ours = np.concatenate([live, t])

        from mabench.agents.mpc.problem import CENTRED_WARM_START

        print("IPOPT options, interleaved replay (the agents act on every observation in turn, 3 rounds):")
        step_checks = {"ipopt.fast_step_computation": "no"}
        labels = [
            "  ours",
            "  centred warm start",
            "  with IPOPT's step checks (fast_step no)",
            "  MUMPS's automatic scaling (IPOPT default)",
            "  before (294bb6b): centred + step checks",
        ]
        agents = [
            MPCAgent(),
            with_ipopt_options(CENTRED_WARM_START),
            with_ipopt_options(step_checks),
            with_ipopt_options(drop=("ipopt.mumps_scaling", "ipopt.mumps_permuting_scaling")),
            with_ipopt_options({**CENTRED_WARM_START, **step_checks}),
        ]
        runs = replay_interleaved(episodes, agents)
        for label, t in zip(labels, runs):
            print(fmt(label, t))
        for label, t in zip(labels[1:], runs[1:]):
            print(
                f"  {label.strip()} / ours: ratio of medians {np.median(t) / np.median(runs[0]):.3f}, "
                f"of means {t.mean() / runs[0].mean():.3f}"
            )

    check, reference = time_parts(episodes)
    print("outside the solver (timed alone on the same observations):")
    print(fmt("  conflict check (published rule's update)", check))
    print(fmt("  reference (sample_reference)", reference))
    print("IPOPT floor (the same problem re-solved from its converged solution):")
    print("\n".join(ipopt_floor(episodes)))

    if not args.anchor.exists():
        print(f"anchor not found at {args.anchor}; pass --anchor")
        return 1
    anchor = time_anchor(load_anchor(args.anchor), episodes, args.anchor_steps)
    print(fmt("anchor (rebuild solver every step)", anchor))
    ratio = np.median(anchor) / np.median(ours)
    print(f"ratio anchor median / our median (ipopt, warm, live + replay): {ratio:.1f}x")
    if not args.no_variants:
        plus, _ = replay(episodes, avoidance="plus")
        print(fmt("replay [plus rule], again after the anchor", plus))
        print(f"ratio anchor median / mpc_plus median (plus rule, replay): {np.median(anchor) / np.median(plus):.1f}x")
    alt_ours, alt_anchor = time_alternating(load_anchor(args.anchor), episodes)
    print("alternating (an anchor solve after every second act of ours, same observations):")
    print(fmt("  ours", alt_ours))
    print(fmt("  anchor", alt_anchor))
    print(f"  ratio of medians: {np.median(alt_anchor) / np.median(alt_ours):.1f}x")
    alt_plus, alt_anchor = time_alternating(load_anchor(args.anchor), episodes, avoidance="plus")
    print("alternating, mpc_plus (the plus rule) against the anchor the same way:")
    print(fmt("  mpc_plus", alt_plus))
    print(fmt("  anchor", alt_anchor))
    print(f"  ratio of medians: {np.median(alt_anchor) / np.median(alt_plus):.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
