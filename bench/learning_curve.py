"""Success against training minutes (issue 17, req. 7): evaluate chosen checkpoints of one run
and tabulate them.

    python train.py --scale mini --steps 14500 --save-every 2900 --eval-episodes 0 --out RUN
    python -m bench.learning_curve --run RUN --steps 2900 5800 8700 11600 14500 \\
        --episodes 10 --first-seed 100 --seconds-per-step 0.268 --out docs/curve.json

Each step is evaluated by `eval.py --step` in a subprocess (the MJX flag, one process per
checkpoint), on evaluation seeds the headline does not use. Training minutes = step x
`--seconds-per-step`, the step time measured with the machine alone (docs/RESULTS.md): the
curve's run itself may share the machine, its wall time is not the figure. A step already
evaluated (its results.json exists under RUN/curve/) is read, not rerun, so the curve can be
built in pieces. The checkpoints of one long cosine schedule are a lower bound on runs that
stop (and decay) at that step.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys


def _parse(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--run", required=True, help="a run folder written by train.py")
    p.add_argument("--steps", type=int, nargs="+", required=True)
    p.add_argument("--suite", default="goal")
    p.add_argument("--episodes", type=int, default=10, help="per task")
    p.add_argument("--first-seed", type=int, default=100)
    p.add_argument(
        "--seconds-per-step",
        type=float,
        required=True,
        help="the config's step time measured alone (for the minutes axis)",
    )
    p.add_argument("--out", default=None, help="also write the curve JSON here")
    return p.parse_args(argv)


def evaluate_step(run: str, step: int, suite: str, episodes: int, first_seed: int) -> dict:
    out = os.path.join(run, "curve", f"{suite}-step{step}-seed{first_seed}-{episodes}x")
    path = os.path.join(out, "results.json")
    if not os.path.isfile(path):
        cmd = [
            sys.executable,
            "eval.py",
            "--checkpoint",
            run,
            "--step",
            str(step),
            "--suite",
            suite,
            "--episodes",
            str(episodes),
            "--seeds",
            "1",
            "--first-seed",
            str(first_seed),
            "--videos",
            "0",
            "--no-progress",
            "--out",
            out,
        ]
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        subprocess.run(cmd, check=True, cwd=root)
    with open(path) as f:
        return json.load(f)["suites"][suite]


def curve_row(step: int, seconds_per_step: float, result: dict) -> dict:
    return {
        "step": step,
        "train_minutes": round(step * seconds_per_step / 60, 1),
        "success": result["success"],
        "episodes": result["episodes"],
        "tasks": {t: r["success"] for t, r in result["tasks"].items()},
    }


def main(argv=None) -> int:
    args = _parse(argv)
    if args.seconds_per_step <= 0 or args.episodes < 1:
        print("learning_curve: --seconds-per-step must be > 0 and --episodes >= 1", file=sys.stderr)
        return 2
    rows = [
        curve_row(
            s,
            args.seconds_per_step,
            evaluate_step(args.run, s, args.suite, args.episodes, args.first_seed),
        )
        for s in sorted(args.steps)
    ]
    result = {
        "run": os.path.abspath(args.run),
        "suite": args.suite,
        "first_seed": args.first_seed,
        "seconds_per_step": args.seconds_per_step,
        "rows": rows,
    }
    print(
        "| step | training min | success | "
        + " | ".join(f"I{i + 1}" for i in range(len(rows[0]["tasks"])))
        + " |"
    )
    for r in rows:
        print(
            f"| {r['step']} | {r['train_minutes']} | {r['success']:.0%} ({r['episodes']} ep.) | "
            + " | ".join(f"{v:.0%}" for v in r["tasks"].values())
            + " |"
        )
    if args.out:
        from leevla_jax.fileio import write_json

        write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
