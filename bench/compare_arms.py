"""Two training configurations ("arms") compared on closed-loop success, with both noises.

    python -m bench.compare_arms --arm LEEVLA RUN_A/eval RUN_B/eval --arm OFT RUN_C/eval RUN_D/eval \
        [--suite goal] [--json OUT.json]

Each folder is an `eval.py --out` folder (or its results.json) of one training seed, all evaluated
on the same initial states (same `--first-seed`, `--episodes`); FOLDER@K takes only the K-th
evaluation seed of a multi-seed evaluation. Printed and written:

- per run: success and its binomial standard error sqrt(p(1-p)/n);
- per arm: the mean over its training seeds and their sample std (which contains the binomial
  noise of each run and the training-seed noise);
- the difference of the arm means, its standard error sqrt(s_a^2/k_a + s_b^2/k_b) from the
  seeds (Welch; with two seeds per arm it has few degrees of freedom, the t quantile says how
  few), the binomial-only standard error of the difference, and per task the difference of the
  arm means. Episodes are paired across runs by their initial state, so the per-episode table
  (`paired`) counts the initial states that one arm solves in every seed and the other in none.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np
from scipy import stats

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from leevla_jax import fileio  # noqa: E402


def load_outcomes(folder: str, suite: str) -> dict[str, np.ndarray]:
    """{task: i[episodes]} of one eval folder's results.json: all its evaluation seeds
    concatenated, or with FOLDER@K only the K-th."""
    folder, _, k = folder.partition("@")
    path = os.path.join(folder, "results.json") if os.path.isdir(folder) else folder
    with open(path) as fh:
        res = json.load(fh)["suites"]
    if suite not in res:
        raise SystemExit(f"{path}: no suite {suite!r} (has {sorted(res)})")
    out = {}
    for task, r in res[suite]["tasks"].items():
        seeds = r["outcomes"] if not k else [r["outcomes"][int(k)]]
        out[task] = np.concatenate([np.asarray(o, np.int64) for o in seeds])
    return out


def compare(arms: dict[str, list[dict[str, np.ndarray]]]) -> dict:
    """arms: {name: [outcomes per training seed]} -> the figures of the module docstring."""
    names = list(arms)
    if len(names) != 2:
        raise SystemExit(f"need exactly two arms, got {names}")
    tasks = list(arms[names[0]][0])
    for name in names:
        for outcomes in arms[name]:
            if list(outcomes) != tasks or any(
                len(outcomes[t]) != len(arms[names[0]][0][t]) for t in tasks
            ):
                raise SystemExit(f"arm {name}: the runs were not evaluated on the same episodes")
    # {arm: i[runs, episodes]}: every run's outcomes, tasks in order, paired by initial state
    flat = {n: np.array([np.concatenate([o[t] for t in tasks]) for o in arms[n]]) for n in names}
    out: dict = {"tasks": tasks, "arms": {}}
    for name in names:
        runs = flat[name]
        rates = np.array([r.mean() for r in runs])
        out["arms"][name] = {
            "seeds": len(runs),
            "success": rates.tolist(),
            "binomial_se": [float(np.sqrt(p * (1 - p) / len(r))) for p, r in zip(rates, runs)],
            "mean": float(rates.mean()),
            "seed_std": float(rates.std(ddof=1)) if len(rates) > 1 else None,
            "per_task": {t: float(np.mean([o[t].mean() for o in arms[name]])) for t in tasks},
        }
    a, b = (out["arms"][n] for n in names)
    diff = a["mean"] - b["mean"]
    n_eps = sum(len(arms[names[0]][0][t]) for t in tasks)
    binom_var = sum(
        np.mean([p * (1 - p) for p in arm["success"]]) / n_eps / arm["seeds"] for arm in (a, b)
    )
    res = {"difference": diff, "binomial_se": float(np.sqrt(binom_var))}
    if a["seed_std"] is not None and b["seed_std"] is not None:
        va, vb = a["seed_std"] ** 2 / a["seeds"], b["seed_std"] ** 2 / b["seeds"]
        se = float(np.sqrt(va + vb))
        dof = (va + vb) ** 2 / (va**2 / (a["seeds"] - 1) + vb**2 / (b["seeds"] - 1)) if se else 0
        res.update(seed_se=se, welch_dof=float(dof))
        if se > 0:
            res.update(
                t=diff / se,
                p_two_sided=float(2 * stats.t.sf(abs(diff / se), dof)),
                t95_halfwidth=float(stats.t.ppf(0.975, dof) * se),
            )
    res["per_task"] = {t: a["per_task"][t] - b["per_task"][t] for t in tasks}
    solved = {n: flat[n].all(axis=0) for n in names}
    failed = {n: ~flat[n].any(axis=0) for n in names}
    res["paired"] = {
        f"{names[0]} always, {names[1]} never": int(np.sum(solved[names[0]] & failed[names[1]])),
        f"{names[1]} always, {names[0]} never": int(np.sum(solved[names[1]] & failed[names[0]])),
    }
    out["comparison"] = res
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--arm", nargs="+", action="append", metavar=("NAME", "EVAL_DIR"), required=True)
    p.add_argument("--suite", default="goal")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    arms = {}
    for name, *folders in args.arm:
        if not folders:
            raise SystemExit(f"--arm {name}: give at least one eval folder")
        arms[name] = [load_outcomes(f, args.suite) for f in folders]
    out = compare(arms)
    for name, arm in out["arms"].items():
        runs = ", ".join(
            f"{100 * p:.1f} ± {100 * se:.1f}" for p, se in zip(arm["success"], arm["binomial_se"])
        )
        std = "" if arm["seed_std"] is None else f", seed std {100 * arm['seed_std']:.1f}"
        print(f"{name}: mean {100 * arm['mean']:.1f} % ({runs} binomial s.e.{std})")
    c = out["comparison"]
    line = f"difference {100 * c['difference']:+.1f} points, binomial s.e. {100 * c['binomial_se']:.1f}"
    if "t" in c:
        line += (
            f", seed s.e. {100 * c['seed_se']:.1f} (Welch t = {c['t']:.2f}, dof {c['welch_dof']:.1f},"
            f" p = {c['p_two_sided']:.3f}, 95 % half-width {100 * c['t95_halfwidth']:.1f})"
        )
    print(line)
    print("per task: " + ", ".join(f"{t} {100 * d:+.0f}" for t, d in c["per_task"].items()))
    print("paired initial states: " + ", ".join(f"{k}: {v}" for k, v in c["paired"].items()))
    if args.json:
        fileio.write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
