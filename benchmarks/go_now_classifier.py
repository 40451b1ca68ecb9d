"""Could a learned gap acceptance pick the moments where driving on works? (docs/mpc_plus.md)

Reads the samples of ``go_now.py --then mpc_plus --commit 1.0`` (each: a moment where the
full-speed profile meets a conflict, and the outcome of driving on for 1 s and then handing back to
the rule) and fits a gradient-boosted classifier of "driving on collides" (scikit-learn's
``HistGradientBoostingClassifier``), cross-validated by episode (5 folds of seeds, so no episode
informs its own predictions). Features: the most imminent conflict's (``--features imminent``), or
the whole observed scene recorded with ``go_now.py --scene`` (``--features scene``), each with the
episode time.

The policy evaluated offline: in each episode, drive on at the first sampled moment whose predicted
collision probability is below ``tau`` (the branch's outcome is then the episode's), else keep the
rule's own outcome. The printout compares it with the rule's outcomes for a range of ``tau``.

With ``--test``, the classifier is fitted on all the samples and evaluated the same way on the
samples of other seeds. With ``--drive``, it is fitted on all the samples and drives: ``mpc_plus`` on
the seeds given (use seeds the samples do not come from), and where its full-speed profile meets a
conflict (sampled as ``go_now.py`` does, at most every 0.5 s) and the predicted probability is below
``--tau``, the ego drives on at the limit for 1 s, as in the branches (the MPC tracking the limit, or
with ``--blind`` the branches' pure-pursuit follower).

    pip install scikit-learn   # a development tool, not a mabench dependency
    python benchmarks/go_now_classifier.py benchmarks/results/go_now_hard_commit1_*.txt
    python benchmarks/go_now_classifier.py --features scene scene_*.txt          # go_now.py --scene output
    python benchmarks/go_now_classifier.py --features scene scene_5[0-4]*.txt --test scene_5[67]*.txt
    python benchmarks/go_now_classifier.py --features scene scene_*.txt --drive --seed 5600 --episodes 300
"""

from __future__ import annotations

import argparse
import collections
import json
import sys

import numpy as np

IMMINENT = ("t_first", "dist", "r_centre", "speed", "rel_heading", "ego_speed", "conflicts", "t")
TAUS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.1)
OUTCOMES = ("success", "collision", "timeout")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", help="JSON lines of go_now.py --then mpc_plus")
    p.add_argument("--features", choices=("imminent", "scene"), default="imminent")
    p.add_argument("--folds", type=int, default=5)
    p.add_argument("--test", nargs="+", metavar="FILE", help="fit on FILES, evaluate offline on these (other seeds)")
    p.add_argument("--drive", action="store_true", help="drive mpc_plus with the fitted gate (scene features)")
    p.add_argument("--tau", type=float, default=0.02, help="--drive: drive on below this collision probability")
    p.add_argument("--once", action="store_true", help="--drive: at most one drive-on per episode (as offline)")
    p.add_argument("--blind", action="store_true", help="--drive: drive on with the branches' blind follower")
    p.add_argument("--scenario", default="intersection-hard")
    p.add_argument("--seed", type=int, default=5600, help="--drive: first seed (below 10,000, not a sample's)")
    p.add_argument("--episodes", type=int, default=300)
    args = p.parse_args(argv)
    try:
        from sklearn.ensemble import HistGradientBoostingClassifier
        from sklearn.model_selection import GroupKFold
    except ImportError:
        sys.exit("go_now_classifier.py needs scikit-learn (a development tool): pip install scikit-learn")
    rows, x = load(args.files, args.features)
    y = np.array([r["go"] == "collision" for r in rows])
    groups = np.array([r["seed"] for r in rows])

    def fresh():
        return HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05, min_samples_leaf=20, random_state=0)

    if args.drive:
        if args.features != "scene":
            sys.exit("--drive needs --features scene")
        drive(fresh().fit(x, y), args)
        return
    if args.test:
        model = fresh().fit(x, y)
        rows, x = load(args.test, args.features)
        print(f"# fitted on {len(y)} samples of {' '.join(args.files)}; evaluated on {' '.join(args.test)}")
        table(rows, model.predict_proba(x)[:, 1], args.features)
        return
    p_coll = np.zeros(len(rows))
    for train, test in GroupKFold(args.folds).split(x, y, groups):
        p_coll[test] = fresh().fit(x[train], y[train]).predict_proba(x[test])[:, 1]
    table(rows, p_coll, args.features)


def load(files: list[str], features: str) -> tuple[list[dict], np.ndarray]:
    """The samples of ``files`` and their feature matrix."""
    rows = [json.loads(line) for name in files for line in open(name) if line.startswith("{")]
    if features == "scene":
        rows = [r for r in rows if "scene" in r]
        if not rows:
            sys.exit("--features scene needs samples recorded with go_now.py --scene")
        return rows, np.array([r["scene"] + [r["t"]] for r in rows])
    return rows, np.array([[r[k] for k in IMMINENT] for r in rows], float)


def table(rows: list[dict], p_coll: np.ndarray, features: str) -> None:
    """The offline policy's outcomes for each ``tau`` (drive on at the first moment below it)."""
    y = np.array([r["go"] == "collision" for r in rows])
    episodes = collections.defaultdict(list)
    for i, r in enumerate(rows):
        episodes[r["seed"]].append(i)
    own = {seed: rows[ix[0]]["episode"] for seed, ix in episodes.items()}
    print(
        f"# {len(rows)} samples of {len(episodes)} episodes ({features} features); "
        f"driving on collides in {y.mean():.1%} of them"
    )
    print(f"# the rule's own outcomes in these episodes: {count(own.values())}")
    print("# tau    accepted samples (they collide in)   policy success / collision / timeout")
    for tau in TAUS:
        outcome = {}
        for seed, ix in episodes.items():
            go = [i for i in sorted(ix, key=lambda i: rows[i]["t"]) if p_coll[i] < tau]
            outcome[seed] = rows[go[0]]["go"] if go else own[seed]
        taken = p_coll < tau
        share = y[taken].mean() if taken.any() else 0.0
        c = count(outcome.values())
        print(
            f"  {tau:5.3f}  {taken.sum():6d} ({share:5.1%})                     "
            f"{c['success']} / {c['collision']} / {c['timeout']}"
        )


def drive(model, args) -> None:
    """``mpc_plus`` with the fitted gate in closed loop: one line per episode and the totals."""
    from go_now import NEAR_JUNCTION, THROUGH_Y, scene

    import mabench
    from mabench.agents.baselines import LaneFollow

    env = mabench.make(args.scenario)
    agent = mabench.make_agent("mpc_plus", env.observation_space("ego"), env.action_space("ego"))
    rule, plan = agent.collision, agent.collision.update
    gate = {"k": 0, "last": -99, "go": 0, "gated": 0, "on": False}
    blind = LaneFollow(speed=10.0, gain=2.0)  # the branches' driver (go_now.branch)

    def drive_on(v_cruise: float) -> bool:  # the full-speed profile, not engaged: the limit is tracked
        gate["on"] = True
        rule.level, rule.active, rule.crossing, rule._s_cross = 0, False, None, np.inf
        rule._target = rule.levels[0] * max(v_cruise, 1.0)
        return False

    def update(state, route, neighbours, v_cruise=0.0):
        active = plan(state, route, neighbours, v_cruise)
        k = gate["k"]
        gate["k"] += 1
        gate["on"] = False
        if gate["go"] > 0:
            gate["go"] -= 1
            return drive_on(v_cruise)
        near = np.hypot(state[0], state[1]) < NEAR_JUNCTION and state[1] > THROUGH_Y
        spent = args.once and gate["gated"] > 0
        if rule.last_conflicts[0][0].any() and near and k - gate["last"] >= 5 and not spent:
            gate["last"] = k
            feats = scene({"state": state, "neighbours": neighbours}, rule) + [round(k * 0.1, 1)]
            if model.predict_proba(np.array([feats]))[0, 1] < args.tau:
                gate["go"], gate["gated"] = 9, gate["gated"] + 1
                return drive_on(v_cruise)
        return active

    rule.update = update
    totals = collections.Counter()
    for seed in range(args.seed, args.seed + args.episodes):
        obs, _ = env.reset(seed=seed)
        agent.reset("ego", seed)
        gate.update(k=0, last=-99, go=0, gated=0, on=False)
        while True:
            action = agent.act(obs["ego"])
            if args.blind and gate["on"]:
                action = blind.act(obs["ego"])
            obs, _, term, trunc, info = env.step({"ego": action})
            if term["ego"] or trunc["ego"]:
                break
        totals[info["ego"]["outcome"]] += 1
        print(json.dumps({"seed": seed, "outcome": info["ego"]["outcome"], "gated": gate["gated"]}), flush=True)
    print(
        f"# {args.scenario}, seeds {args.seed}-{args.seed + args.episodes - 1}, tau {args.tau}: {count(totals.elements())}"
    )


def count(outcomes) -> dict:
    c = collections.Counter(outcomes)
    return {k: c[k] for k in OUTCOMES}


if __name__ == "__main__":
    main()
