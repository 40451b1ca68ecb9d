"""Planted bugs: each one is put into a copy of the package, the tests meant to catch it run there,
and the script reports whether they did (three hand-made mutation audits; the list is the bugs that
once got past the suite, each now with a test of its own).

    python benchmarks/planted_bugs.py           # all 79, about 35 minutes on 2 cores
    python benchmarks/planted_bugs.py P5 W1     # some, by name
    python benchmarks/planted_bugs.py --control # first check each test selection passes unchanged

The repository is never edited: ``mabench/`` and ``tests/`` are copied to a temporary directory,
which comes first on ``PYTHONPATH`` for the test run. Exit status 1 when a bug is not caught.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (name, file, text, replacement, tests that must fail)
BUGS = (
    (
        "P5",
        "mabench/agents/mpc/published.py",
        "np.where(c[0], c[2], np.iinfo",
        "np.where(c[0], c[3], np.iinfo",
        "tests/test_collision_rules.py",
    ),
    (
        "P7",
        "mabench/agents/mpc/published.py",
        "STOP_MARGIN, A_MAX) if self.active",
        "0.0, A_MAX) if self.active",
        "tests/test_collision_rules.py",
    ),
    (
        "P8",
        "mabench/agents/mpc/published.py",
        "s = s_end + float(np.hypot(*(point - xy[-1])))",
        "s = s_end",
        "tests/test_collision_rules.py",
    ),
    (
        "P12",
        "mabench/agents/mpc/published.py",
        "                    done = True\n                    break\n",
        "",
        "tests/test_collision_rules.py",
    ),
    (
        "P13",
        "mabench/agents/mpc/published.py",
        "W_V_ACTIVE = 100.0",
        "W_V_ACTIVE = 10.0",
        "tests/test_collision_rules.py",
    ),
    (
        "R6",
        "mabench/agents/mpc/agent.py",
        'v = max(float(np.asarray(observation["state"], dtype=float)[3]), float(limits[0]))',
        'v = float(np.asarray(observation["state"], dtype=float)[3])',
        "tests/test_collision_rules.py",
    ),
    ("X1", "mabench/agents/mpc/plus.py", "(p >= previous or", "(p > previous or", "tests/test_collision_rules.py"),
    (
        "X2",
        "mabench/agents/mpc/plus.py",
        "rate = self.accel if target > v0 else self.decel",
        "rate = self.decel if target > v0 else self.accel",
        "tests/test_collision_rules.py",
    ),
    (
        "X3",
        "mabench/agents/mpc/plus.py",
        "rx * np.cos(tangent_heading) + ry * np.sin(tangent_heading) < 0.0",
        "rx * np.cos(tangent_heading) + ry * np.sin(tangent_heading) < 5.0",
        "tests/test_collision_rules.py",
    ),
    (
        "X5",
        "mabench/agents/mpc/plus.py",
        "best = int(np.argmax(t_move))",
        "best = int(np.argmin(t_move))",
        "tests/test_collision_rules.py",
    ),
    (
        "X6",
        "mabench/agents/mpc/plus.py",
        "s1 = 0.5 * (v0 + target) * t1",
        "s1 = v0 * t1",
        "tests/test_collision_rules.py",
    ),
    (
        "O3",
        "mabench/scenarios/intersection.py",
        "EXIT_DISTANCE = 25.0",
        "EXIT_DISTANCE = 12.5",
        "tests/test_outcomes.py",
    ),
    ("O5", "mabench/scenarios/merge.py", "SUCCESS_X = 370.0", "SUCCESS_X = 360.0", "tests/test_outcomes.py"),
    (
        "R1",
        "mabench/scenarios/route.py",
        'i = np.clip(np.searchsorted(self.s, s, side="right") - 1',
        'i = np.clip(np.searchsorted(self.s, s, side="left") - 1',
        "tests/test_scenarios.py -k route_speed_limits_change",
    ),
    (
        "R2",
        "mabench/scenarios/route.py",
        'limits[np.clip(np.searchsorted(s, self.s, side="right") - 1,',
        'limits[np.clip(np.searchsorted(s, self.s, side="right"),',
        "tests/test_scenarios.py -k route_speed_limits_change",
    ),
    (
        "N3",
        "mabench/scenarios/base.py",
        "pts, limit = waypoints[ahead, :2], waypoints[ahead[-1], 3]",
        "pts, limit = waypoints[ahead, :2], waypoints[ahead[0], 3]",
        "tests/test_scenarios.py -k navigation_of_a_car",
    ),
    (
        "N5",
        "mabench/scenarios/route.py",
        "lateral = -dx * np.sin(h) + dy * np.cos(h)",
        "lateral = dx * np.sin(h) - dy * np.cos(h)",
        "tests/test_scenarios.py -k navigation_of_a_car",
    ),
    (
        "W1",
        "mabench/scenarios/base.py",
        "min(v / self.config.v_max, 1.5)",
        "min(v / self.config.v_max, 1.0)",
        "tests/test_scenarios.py -k reward_terms",
    ),
    (
        "W2",
        "mabench/scenarios/base.py",
        "(1.0 - 2.0 * d) ** 2 if d < 0.5",
        "(1.0 - d) ** 2 if d < 0.5",
        "tests/test_scenarios.py -k reward_terms",
    ),
    (
        "W3",
        "mabench/scenarios/base.py",
        "abs(acceleration - self._prev_acc[agent])",
        "abs(acceleration)",
        "tests/test_scenarios.py -k reward_terms",
    ),
    (
        "W4",
        "mabench/scenarios/base.py",
        "(LANE_WIDTH / 2), -1.0)",
        "(LANE_WIDTH / 2), 0.0)",
        "tests/test_scenarios.py -k reward_terms",
    ),
    (
        "C1",
        "mabench/agents/mpc/problem.py",
        "Q_PERP, Q_PAR, Q_THETA = 4.0, 2.0, 0.5",
        "Q_PERP, Q_PAR, Q_THETA = 2.0, 4.0, 0.5",
        "tests/test_mpc.py -k cost_is_eq",
    ),
    ("C2", "mabench/agents/mpc/problem.py", "Q_TERM_V = 20.0", "Q_TERM_V = 2.0", "tests/test_mpc.py -k cost_is_eq"),
    (
        "C6",
        "mabench/agents/mpc/problem.py",
        "R_U, R_DU = 0.01, 0.01",
        "R_U, R_DU = 0.01, 0.1",
        "tests/test_mpc.py -k cost_is_eq",
    ),
    (
        "S4",
        "mabench/evaluation/leaderboard.py",
        '        row["p_holm"] = adj\n',
        '        row["p_holm"] = row["p"]\n',
        "tests/test_leaderboard.py -k ablation_rows",
    ),
    (
        "A1",
        "mabench/training.py",
        '"gae_lambda": 0.95,',
        '"gae_lambda": 0.9,',
        "tests/test_training.py -k hyper_parameters_reach",
    ),
    (
        "A2",
        "mabench/training.py",
        '"vf": hp["net_arch"]}',
        '"vf": hp["net_arch"][:1]}',
        "tests/test_training.py -k hyper_parameters_reach",
    ),
    (
        "A5",
        "mabench/training.py",
        "venv.seed(cfg.seed + int(model.num_timesteps))",
        "venv.seed(cfg.seed)",
        "tests/test_training.py -k resume_checks_the_seed",
    ),
    (
        "A6",
        "mabench/training.py",
        '("agent", "scenario", "seed", "controlled_vehicles"',
        '("agent", "scenario", "controlled_vehicles"',
        "tests/test_training.py -k resume_checks_the_seed",
    ),
    (
        "A7",
        "mabench/training.py",
        "        self._last_obs = obs\n        return self._policy_obs(obs), rewards",
        "        return self._policy_obs(obs), rewards",
        "tests/test_training.py -k physical_units",
    ),
    (
        "A8",
        "mabench/training.py",
        "            return u * ACTION_HIGH\n        obs = self._last_obs[agent]",
        "            return u\n        obs = self._last_obs[agent]",
        "tests/test_training.py -k physical_units",
    ),
    (
        "B2",
        "mabench/agents/learned.py",
        "return float(route[0, 3])",
        "return float(route[-1, 3])",
        "tests/test_training.py -k physical_units",
    ),
    (
        "B3",
        "mabench/agents/checkpoint.py",
        '            or not np.allclose(stored["low"], expected["low"])\n',
        "",
        "tests/test_checkpoint.py -k other_bounds",
    ),
    (
        "B5",
        "mabench/agents/learned.py",
        "[int(seed), zlib.crc32(agent_id.encode()), 0x76726566]",
        "[int(seed), 0x76726566]",
        "tests/test_quality.py -k random_reference_differs",
    ),
    (
        "M1",
        "mabench/evaluation/marl.py",
        "STOPPED_SPEED = 1.0",
        "STOPPED_SPEED = 0.5",
        "tests/test_marl.py -k deadlock_is",
    ),
    (
        "M4",
        "mabench/evaluation/marl.py",
        '"deadlock": stopped >= 2,',
        '"deadlock": stopped >= len(cars),',
        "tests/test_marl.py -k deadlock_is",
    ),
    (
        "R7",
        "mabench/evaluation/runner.py",
        'successes = [r["steps"] for r in records if r["outcome"] == "success"]',
        'successes = [r["steps"] for r in records]',
        "tests/test_runner.py -k summary_rates",
    ),
    (
        "R8",
        "mabench/evaluation/runner.py",
        '"rate": counts[o] / n if n',
        '"rate": counts[o] / spec.episodes if n',
        "tests/test_runner.py -k summary_rates",
    ),
    (
        "R9",
        "mabench/evaluation/episode.py",
        '                    if agent_id == "ego":\n                        times.append',
        "                    if True:\n                        times.append",
        "tests/test_runner.py -k traffic_agents_get",
    ),
    (
        "R10",
        "mabench/evaluation/episode.py",
        "dict(self.agent_options) if (self.traffic_agent or self.agent) == self.agent else {}",
        "dict(self.agent_options)",
        "tests/test_runner.py -k traffic_agents_get",
    ),
    (
        "F1",
        "mabench/scenarios/observation.py",
        "CONFLICT_RANGE = 45.0",
        "CONFLICT_RANGE = 30.0",
        "tests/test_scenarios.py -k conflict_distance",
    ),
    (
        "F2",
        "mabench/scenarios/observation.py",
        "(POSITION_RANGE, POSITION_RANGE, np.pi, VELOCITY_RANGE)",
        "(POSITION_RANGE, POSITION_RANGE, VELOCITY_RANGE, np.pi)",
        "tests/test_scenarios.py -k perception_noise",
    ),
    (
        "F4",
        "mabench/scenarios/observation.py",
        "nb[present, 1:] += rng.normal(0.0, sigma, (int(present.sum()), 5)) * scale",
        "nb[:, 1:] += rng.normal(0.0, sigma, (len(nb), 5)) * scale",
        "tests/test_scenarios.py -k perception_noise",
    ),
    (
        "I1",
        "mabench/scenarios/intersection.py",
        "origin = i % 4",
        "origin = (i + 1) % 4",
        "tests/test_scenarios.py -k extra_controlled",
    ),
    (
        "I3",
        "mabench/scenarios/intersection.py",
        "np.linalg.norm(v.position - vehicle.position) >= 15.0",
        "np.linalg.norm(v.position - vehicle.position) >= 1.0",
        "tests/test_scenarios.py -k extra_controlled",
    ),
    (
        "I4",
        "mabench/scenarios/intersection.py",
        'self._destinations[f"agent_{i}"] = destination',
        'self._destinations[f"agent_{i}"] = self.EGO_DESTINATION',
        "tests/test_scenarios.py -k extra_controlled",
    ),
    (
        "L1",
        "mabench/cli/train.py",
        "value is not None and value < 1:",
        "value is not None and value < 0:",
        "tests/test_training.py -k refuse_mistakes",
    ),
    (
        "F3",
        "mabench/scenarios/base.py",
        "[int(seed), 0x6E6F6973]",
        "[0, 0x6E6F6973]",
        "tests/test_scenarios.py -k perception_noise",
    ),
    (
        "Y1",
        "mabench/agents/mpc/plus.py",
        "        if d_best < 1.0:\n",
        "        if d_best < 2.0:\n",
        "tests/test_collision_rules.py -k within_1_m",
    ),
    (
        "Y2",
        "mabench/agents/mpc/plus.py",
        "        cap = max(abs(r), lat_max / max(v, 1e-6))",
        "        cap = lat_max / max(v, 1e-6)",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y3",
        "mabench/agents/mpc/plus.py",
        "if r * r_next < 0.0:",
        "if r * r_next <= 0.0:",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y4",
        "mabench/agents/mpc/plus.py",
        "r_next = cap if r_next > 0 else -cap",
        "r_next = cap",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y5",
        "mabench/agents/mpc/plus.py",
        "yaw_acc[ok] = (yaw[ok] - self._prev_yaw[turning[ok]]) / self.dt",
        "yaw_acc[ok] = (yaw[ok] - self._prev_yaw[ok]) / self.dt",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y6",
        "mabench/agents/mpc/plus.py",
        "yaw_acc[ok] = (yaw[ok] - self._prev_yaw[turning[ok]]) / self.dt",
        "yaw_acc[ok] = (self._prev_yaw[turning[ok]] - yaw[ok]) / self.dt",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y7",
        "mabench/agents/mpc/plus.py",
        "self._yaw_acc = np.clip(yaw_acc, -self.yaw_accel_max, self.yaw_accel_max)",
        "self._yaw_acc = yaw_acc",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y8",
        "mabench/agents/mpc/plus.py",
        'if self.yaw_accel_max > 0 and self.prediction == "ctrv":',
        "if self.yaw_accel_max > 0:",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y9",
        "mabench/agents/mpc/plus.py",
        "        yaw_accel_max: float = 0.0,",
        "        yaw_accel_max: float = 5.0,",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y10",
        "mabench/agents/mpc/plus.py",
        '"yaw_accel_max": (0.0, 50.0),',
        '"yaw_accel_max": (-50.0, 50.0),',
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "Y11",
        "mabench/agents/mpc/plus.py",
        "            self._prev_yaw = yaw.copy()\n",
        "",
        "tests/test_collision_rules.py -k turn_rate_change",
    ),
    (
        "K1",
        "mabench/agents/checkpoint.py",
        'options = {**ADDED_AVOIDANCE_OPTIONS.get(rule, {}), **(meta["avoidance_options"] or {})}',
        'options = {**(meta["avoidance_options"] or {}), **ADDED_AVOIDANCE_OPTIONS.get(rule, {})}',
        "tests/test_checkpoint.py -k added_after",
    ),
    (
        "K2",
        "mabench/agents/checkpoint.py",
        "options = {**ADDED_AVOIDANCE_OPTIONS.get(rule, {}), **LEGACY_AVOIDANCE_OPTIONS.get(rule, {})}",
        "options = dict(LEGACY_AVOIDANCE_OPTIONS.get(rule, {}))",
        "tests/test_checkpoint.py -k added_after",
    ),
    (
        "K3",
        "mabench/agents/checkpoint.py",
        'options = {**ADDED_AVOIDANCE_OPTIONS.get(rule, {}), **(meta["avoidance_options"] or {})}',
        'options = dict(meta["avoidance_options"] or {})',
        "tests/test_checkpoint.py -k added_after",
    ),
    (
        "K4",
        "mabench/agents/checkpoint.py",
        "    if k > 1 or options:  # its training",
        "    if k > 1:  # its training",
        "tests/test_checkpoint.py -k describe_names",
    ),
    (
        "K5",
        "mabench/agents/checkpoint.py",
        '    if k > 1:\n        out["controlled_vehicles"] = k',
        '    if k >= 1:\n        out["controlled_vehicles"] = k',
        "tests/test_checkpoint.py -k describe_names",
    ),
    (
        "K6",
        "mabench/options.py",
        '    cell = scenario if controlled_vehicles == 1 else f"{scenario}@{controlled_vehicles}"',
        '    cell = f"{scenario}@{controlled_vehicles}"',
        "tests/test_checkpoint.py -k describe_names",
    ),
    (
        "K7",
        "mabench/options.py",
        '",".join(f"{k}={v}" for k, v in options.items())',
        '",".join(f"{k}={v!r}" for k, v in options.items())',
        "tests/test_checkpoint.py -k describe_names",
    ),
    (
        "T1",
        "mabench/cli/train.py",
        '    if "controlled_vehicles" in scenario_options:\n        raise MabenchError("--scenario-option controlled_vehicles: give --controlled-vehicles instead")\n',
        "",
        "tests/test_training.py -k checked_and_kept_on_resume",
    ),
    (
        "T2",
        "mabench/cli/train.py",
        '"scenario_options": scenario_options or None,',
        '"scenario_options": scenario_options,',
        "tests/test_training.py -k checked_and_kept_on_resume",
    ),
    (
        "T3",
        "mabench/cli/train.py",
        "controlled_vehicles=cfg.controlled_vehicles, **cfg.scenario_options)",
        "controlled_vehicles=cfg.controlled_vehicles)",
        "tests/test_training.py -k checked_and_kept_on_resume",
    ),
    (
        "E1",
        "mabench/cli/main.py",
        "        _silence_stdout()\n        return 141",
        "        return 141",
        "tests/test_runner.py -k devnull",
    ),
    (
        "E2",
        "mabench/cli/main.py",
        "    os.dup2(devnull, fd)",
        "    os.dup2(fd, devnull)",
        "tests/test_runner.py -k devnull",
    ),
    (
        "G1",
        "mabench/agents/mpc/plus.py",
        "            grow = growth * t\n",
        "            grow = 0.0 * t\n",
        "tests/test_collision_rules.py -k margin_growth",
    ),
    (
        "G2",
        "mabench/agents/mpc/plus.py",
        "            grow = growth * t\n",
        "            grow = growth * (m - 1) * dt\n",
        "tests/test_collision_rules.py -k margin_growth",
    ),
    (
        "G3",
        "mabench/options.py",
        '        if ch in "([":\n            depth += 1',
        '        if ch in "([":\n            depth += 0',
        "tests/test_marl.py -k tuple_option",
    ),
    (
        "G4",
        "mabench/training.py",
        "            if row.get(STEPS_COLUMN, -np.inf) > upto:",
        "            if row.get(STEPS_COLUMN, -np.inf) > np.inf:",
        "tests/test_training.py -k past_its_resume_point",
    ),
    (
        "H1",
        "mabench/evaluation/compare.py",
        "        if seed in first:\n",
        "        if seed in first and False:\n",
        "tests/test_compare.py -k damaged",
    ),
    (
        "H2",
        "mabench/cli/main.py",
        '    if isinstance(old, dict) and str(old.get("schema", "")).startswith("mabench.run/"):\n        return\n    what',
        "    return\n    what",
        "tests/test_runner.py -k not_a_run_result",
    ),
    (
        "H3",
        "mabench/evaluation/leaderboard.py",
        "sum(episode_key(r) in suite_keys and not is_stale(r) for r in done)",
        "sum(not is_stale(r) for r in done)",
        "tests/test_leaderboard.py -k counts_only_the_suites",
    ),
    (
        "H4",
        "mabench/cli/main.py",
        "        if os.path.realpath(args.out) in inputs:",
        "        if os.path.realpath(args.out) in inputs and False:",
        "tests/test_compare.py -k write_over",
    ),
)


def plant(name: str, path: str, old: str, new: str, tests: str) -> str:
    """``caught`` / ``NOT caught`` for one bug, or why it could not be planted."""
    with tempfile.TemporaryDirectory() as tmp:
        for sub in ("mabench", "tests"):
            shutil.copytree(ROOT / sub, Path(tmp) / sub, ignore=shutil.ignore_patterns("__pycache__"))
        target = Path(tmp) / path
        text = target.read_text()
        if text.count(old) != 1:
            return f"not planted: the text occurs {text.count(old)} times in {path}"
        target.write_text(text.replace(old, new))
        env = {**os.environ, "PYTHONPATH": tmp + os.pathsep + os.environ.get("PYTHONPATH", "")}
        run = subprocess.run(
            [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:warnings", "-p", "no:cacheprovider", *tests.split()],
            cwd=tmp,
            env=env,
            capture_output=True,
            text=True,
        )
        return (
            "caught"
            if run.returncode == 1
            else ("NOT caught" if run.returncode == 0 else f"pytest exit {run.returncode}")
        )


def main(argv: list[str]) -> int:
    control = "--control" in argv
    argv = [a for a in argv if a != "--control"]
    chosen = [b for b in BUGS if not argv or b[0] in argv]
    unknown = sorted(set(argv) - {b[0] for b in BUGS})
    if unknown:
        print(f"unknown bug name(s) {', '.join(unknown)}; known: {', '.join(b[0] for b in BUGS)}", file=sys.stderr)
        return 2
    if control:  # each test selection passes on the unchanged copy, so "caught" is the bug's doing
        _, path, old, _, _ = chosen[0]
        for tests in dict.fromkeys(b[4] for b in chosen):
            if plant("control", path, old, old, tests) != "NOT caught":
                print(f"control: {tests} fails without a bug", file=sys.stderr)
                return 2
        print("control: every test selection passes without a bug", flush=True)
    missed = 0
    for name, path, old, new, tests in chosen:
        verdict = plant(name, path, old, new, tests)
        missed += verdict != "caught"
        print(f"{name:4s} {path}: {verdict}", flush=True)
    print(f"{len(chosen) - missed} of {len(chosen)} planted bugs caught")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
