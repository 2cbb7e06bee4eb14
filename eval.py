"""Evaluate a trained LEEVLA policy in closed loop, the LIBERO way (SPEC §7):

    python eval.py --checkpoint RUN_DIR --suite goal --episodes 50 --seeds 3 --out DIR

Writes DIR/results.json, DIR/results.md (the paper's table layout) and DIR/videos/.
"""

from __future__ import annotations

import argparse
import os
import sys

from envs.xla import set_mjx_flag

set_mjx_flag()  # SPEC §9: MJX on CPU; before anything initializes JAX


def check_args(args) -> str | None:
    """The first flag outside its range, as a one-line message (before anything is loaded)."""
    for flag, value, ok, allowed in (
            ("--episodes", args.episodes, args.episodes >= 1, ">= 1"),
            ("--seeds", args.seeds, args.seeds >= 1, ">= 1"),
            ("--videos", args.videos, args.videos >= 0, ">= 0"),
            ("--replan-every", args.replan_every,
             args.replan_every is None or args.replan_every >= 1, ">= 1"),
            ("--temporal-ensemble", args.temporal_ensemble,
             args.temporal_ensemble is None or args.temporal_ensemble >= 0, ">= 0")):
        if not ok:
            return f"{flag} {value}: must be {allowed}"
    return None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a run folder written by train.py")
    p.add_argument("--suite", default="goal", choices=["spatial", "object", "goal", "long", "all"])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seeds", type=int, default=3, help="seeds FIRST..FIRST+N-1")
    p.add_argument("--first-seed", type=int, default=0,
                   help="first evaluation seed (design searches use 100+, the headline 0..2)")
    p.add_argument("--tasks", nargs="*", default=None, help="only these tasks of the suite")
    p.add_argument("--videos", type=int, default=2, help="videos per task")
    p.add_argument("--out", default=None, help="default RUN_DIR/eval-<suite>")
    p.add_argument("--step", type=int, default=None,
                   help="evaluate this checkpoint step of the run (default: the latest)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--replan-every", type=int, default=None, metavar="K",
                   help="re-query the policy every K steps, 1 <= K <= chunk T (default: execute "
                        "the whole chunk, the LIBERO protocol; 1 with --temporal-ensemble)")
    p.add_argument("--temporal-ensemble", type=float, default=None, metavar="M",
                   help="ACT temporal ensembling of overlapping chunks, weights exp(-M*i), i = 0 "
                        "for the oldest prediction (M >= 0; default: off)")
    args = p.parse_args(argv)
    bad = check_args(args)
    if bad:
        print(f"eval.py: {bad}", file=sys.stderr)
        return 2

    import envs
    from leevla_jax.evaluation.checkpoint import load_run
    from leevla_jax.evaluation.cli import run_evaluation
    from leevla_jax.training.run_dir import RunDirError

    suites = list(envs.SUITES) if args.suite == "all" else [args.suite]
    missing = [s for s in suites if s not in envs.SUITES]
    if missing:
        print(f"eval.py: suite(s) {missing} not available; have {sorted(envs.SUITES)}", file=sys.stderr)
        return 2
    try:
        run = load_run(args.checkpoint, args.step)
    except RunDirError as e:
        print(f"eval.py: {e}", file=sys.stderr)
        return 2
    out = args.out or os.path.join(
        args.checkpoint, f"eval-{args.suite}" + ("" if args.step is None else f"-step{args.step}"))
    seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    run_evaluation(run, suites, episodes=args.episodes, seeds=seeds, out_dir=out, tasks=args.tasks,
                   videos_per_task=args.videos, progress=not args.no_progress,
                   replan_every=args.replan_every, temporal_ensemble=args.temporal_ensemble)
    print(open(os.path.join(out, "results.md")).read())
    print(f"results: {out}/results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
