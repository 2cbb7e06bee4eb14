"""Evaluate a trained LEEVLA policy in closed loop, the LIBERO way (SPEC §7):

    python eval.py --checkpoint RUN_DIR --suite goal --episodes 50 --seeds 3 --out DIR

Writes DIR/results.json, DIR/results.md (the paper's table layout) and DIR/videos/.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from typing import Literal

from envs.xla import set_mjx_flag

set_mjx_flag()  # SPEC §9: MJX on CPU; before anything initializes JAX

from leevla_jax.data.workers import default_workers  # noqa: E402  (imports jax: after the flag)


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """Evaluate a trained run in closed loop, the LIBERO way: `python eval.py --checkpoint RUN
    --suite goal --episodes 50 --seeds 3`. Writes OUT/results.json, results.md, videos/."""

    checkpoint: str  # a run folder written by train.py
    suite: Literal["spatial", "object", "goal", "long", "all"] = "goal"  # suite to evaluate
    episodes: int = 50  # episodes per task and seed
    seeds: int = 3  # seeds FIRST..FIRST+N-1
    first_seed: int = 0  # first evaluation seed (design searches use 100+, the headline 0..2)
    tasks: tuple[str, ...] | None = None  # only these tasks of the suite
    videos: int = 2  # videos per task
    out: str | None = None  # output folder (default RUN/eval-<suite>[-step<S>])
    step: int | None = None  # evaluate this checkpoint step of the run (default: the latest)
    weights: Literal["auto", "ema", "online"] = (
        "auto"  # the policy EMA (train.policy_ema > 0) or the online parameters; auto: the EMA where kept
    )
    progress: bool = True  # progress bar
    replan_every: int | None = (
        None  # re-query the policy every K steps, 1 <= K <= chunk T (K = T: the whole chunk, the LIBERO protocol; default: the run's eval.replan_every from config.json, 4 for `mini`, else the whole chunk; 1 with --temporal-ensemble)
    )
    temporal_ensemble: float | None = (
        None  # ACT temporal ensembling of overlapping chunks, weights exp(-M*i), i = 0 the oldest prediction (M >= 0; default: off)
    )
    # One MJX rollout keeps ~1 core busy, so the episodes are split over processes.
    workers: int = default_workers()  # processes; episode e runs in process e % N (1: this one)


def parse_args(argv=None) -> EvalArgs:
    """The command line -> EvalArgs. Raises cli.UsageError (one line) on a bad flag."""
    from leevla_jax.cli import parse

    return parse(
        EvalArgs,
        list(sys.argv[1:] if argv is None else argv),
        prog="eval.py",
        description=EvalArgs.__doc__,
    )


def check_args(args: EvalArgs) -> str | None:
    """The first flag outside its range, as a one-line message (before anything is loaded)."""
    for flag, value, ok, allowed in (
        ("--episodes", args.episodes, args.episodes >= 1, ">= 1"),
        ("--seeds", args.seeds, args.seeds >= 1, ">= 1"),
        ("--videos", args.videos, args.videos >= 0, ">= 0"),
        ("--workers", args.workers, args.workers >= 1, ">= 1"),
        (
            "--replan-every",
            args.replan_every,
            args.replan_every is None or args.replan_every >= 1,
            ">= 1",
        ),
        (
            "--temporal-ensemble",
            args.temporal_ensemble,
            args.temporal_ensemble is None or args.temporal_ensemble >= 0,
            ">= 0",
        ),
    ):
        if not ok:
            return f"{flag} {value}: must be {allowed}"
    return None


def main(argv=None) -> int:
    from leevla_jax.cli import UsageError

    try:
        args = parse_args(argv)
    except UsageError as e:
        print(f"eval.py: {e}", file=sys.stderr)
        return 2
    bad = check_args(args)
    if bad:
        print(f"eval.py: {bad}", file=sys.stderr)
        return 2

    import envs
    from leevla_jax.evaluation.protocol import query_interval
    from leevla_jax.evaluation.trained_run import load_run
    from leevla_jax.evaluation.run_eval import run_evaluation
    from leevla_jax.training.run_dir import RunDirError

    suites = list(envs.SUITES) if args.suite == "all" else [args.suite]
    missing = [s for s in suites if s not in envs.SUITES]
    if missing:
        print(
            f"eval.py: suite(s) {missing} not available; have {sorted(envs.SUITES)}",
            file=sys.stderr,
        )
        return 2
    try:
        run = load_run(args.checkpoint, args.step, args.weights)
    except RunDirError as e:
        print(f"eval.py: {e}", file=sys.stderr)
        return 2
    out = args.out or os.path.join(
        args.checkpoint, f"eval-{args.suite}" + ("" if args.step is None else f"-step{args.step}")
    )
    seeds = tuple(range(args.first_seed, args.first_seed + args.seeds))
    replan_every = args.replan_every
    if replan_every is None and args.temporal_ensemble is None:
        replan_every = run.replan_every  # the run's own chunk execution (config.json)
    try:
        query_interval(run.model_cfg.chunk, replan_every, args.temporal_ensemble)
    except ValueError as e:  # names the field and the run's chunk
        print(f"eval.py: {e}", file=sys.stderr)
        return 2
    run_evaluation(
        run,
        suites,
        episodes=args.episodes,
        seeds=seeds,
        out_dir=out,
        tasks=list(args.tasks) if args.tasks is not None else None,
        videos_per_task=args.videos,
        progress=args.progress,
        replan_every=replan_every,
        temporal_ensemble=args.temporal_ensemble,
        workers=args.workers,
    )
    print(open(os.path.join(out, "results.md")).read())
    print(f"results: {out}/results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
