"""The collection CLI: scripted-expert demonstrations -> LIBERO-layout HDF5 (SPEC §4-5).

    python -m leevla_jax.data.collect --suite goal --episodes 50 --out data/
    python -m leevla_jax.data.collect --suite all --episodes 50 --out data/
    python -m leevla_jax.data.collect --suite goal --episodes 50 --out data/ --workers 1   # one process

Writes `<out>/<suite>/<task>_demo.hdf5`; a rerun skips the tasks whose file is complete
(`leevla_jax/data/collection.py`; the rollouts themselves are `envs/collect.py`'s). `--workers N`
(default min(2, cores)) splits the tasks over N `python -m leevla_jax.data.collect` child
processes and merges their summaries (`leevla_jax/data/workers.py`); the files are the same as
one process's. Exit code: 0 every task complete, 1 some task INCOMPLETE, 2 a bad flag or a
failed worker, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable, Sequence

from envs.batching import MAX_VMAP
from envs.collect import DEFAULT_SHARED_BATCH
from leevla_jax.data.collection import (
    CollectSummary,
    collect_suite,
    format_summary,
    merge_summaries,
    task_file_name,
    write_summary,
)
from leevla_jax.data.workers import (
    default_workers,
    plan_workers,
    run_workers,
    tail_lines,
    task_cost,
    terminate_on_sigterm,
    worker_environ,
)


def worker_argv(args: argparse.Namespace, tasks: Sequence[str], summary_json: str) -> list[str]:
    """The `python -m leevla_jax.data.collect` arguments of one worker: the parent's options with
    `tasks`, `summary_json` and --workers 1 (tests check that every option is forwarded)."""
    argv = [
        "--suite",
        args.suite,
        "--episodes",
        str(args.episodes),
        "--out",
        args.out,
        "--seed",
        str(args.seed),
        "--image-size",
        str(args.image_size),
        "--action-noise",
        repr(args.action_noise),
        "--dart-noise",
        repr(args.dart_noise),
        "--segment",
        str(args.segment),
    ]
    argv += ["--batch", str(args.batch)] if args.batch is not None else []
    argv += ["--overwrite"] if args.overwrite else []
    argv += ["--no-shared"] if args.no_shared else []
    argv += ["--no-progress"] if args.no_progress else []
    return argv + ["--summary-json", summary_json, "--workers", "1", "--tasks", *tasks]


def collect_parallel(
    args: argparse.Namespace,
    suites: dict[str, list[str]],
    cost_of: Callable[[str], float] = task_cost,
    python: Sequence[str] = (sys.executable, "-m", "leevla_jax.data.collect"),
    env: dict | None = None,
) -> tuple[CollectSummary | None, list[str]]:
    """`--workers N > 1`: splits the requested tasks (split_tasks by `cost_of`) over N worker
    processes (`python -m leevla_jax.data.collect`), waits for all, and merges their summaries.
    -> (merged summary of the workers that finished, or None if none did; failure messages)."""
    import tempfile

    todo, parts = plan_workers(args.suite, args.tasks, suites, args.workers, cost_of)
    order = [os.path.join(args.out, s, task_file_name(t)) for s, t in todo]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="collect_workers_") as tmp:
        jsons = [os.path.join(tmp, f"worker{w}.json") for w in range(len(parts))]
        cmds = [list(python) + worker_argv(args, part, js) for part, js in zip(parts, jsons)]
        runs = run_workers(cmds, env if env is not None else worker_environ(os.environ))
        done, failures = [], []
        for w, (part, js, r) in enumerate(zip(parts, jsons, runs)):
            print(
                f"collect: worker {w} ({len(part)} tasks) exit {r.returncode}, {r.seconds:.1f} s, "
                f"peak RSS {r.max_rss_mb:.0f} MB",
                file=sys.stderr,
            )
            j = None
            if r.returncode in (0, 1) and os.path.isfile(js):  # 1 = some task INCOMPLETE
                with open(js) as fh:
                    j = json.load(fh)
            if j is None:
                failures.append(
                    f"worker {w} (tasks {', '.join(part)}) failed with exit code "
                    f"{r.returncode}; the end of its stderr:\n{tail_lines(r.stderr_tail)}"
                )
                continue
            for tm in j["timings"]:
                tm.update(
                    worker_seconds=round(r.seconds, 2), worker_max_rss_mb=round(r.max_rss_mb, 1)
                )
            done.append(j)
    if not done:
        return None, failures
    return merge_summaries(
        done, suite=args.suite, out_dir=args.out, order=order, seconds=time.perf_counter() - t0
    ), failures


def check_args(args, suites: dict[str, list[str]]) -> str | None:
    """The first bad flag as a one-line message (before anything is compiled), else None."""
    if args.suite != "all" and args.suite not in suites:
        return f"--suite {args.suite!r}: no such suite; valid: {', '.join(suites)} or 'all'"
    known = [t for s in (suites if args.suite == "all" else [args.suite]) for t in suites[s]]
    unknown = [t for t in args.tasks or () if t not in known]
    if unknown:
        return (
            f"--tasks: {', '.join(unknown)} not in suite {args.suite!r}; valid: {', '.join(known)}"
        )
    for flag, value, ok, allowed in (
        ("--episodes", args.episodes, args.episodes >= 1, ">= 1"),
        ("--image-size", args.image_size, args.image_size >= 1, ">= 1"),
        (
            "--batch",
            args.batch,
            args.batch is None or 1 <= args.batch <= MAX_VMAP,
            f"in [1, {MAX_VMAP}]",
        ),
        ("--segment", args.segment, args.segment >= 1, ">= 1"),
        ("--action-noise", args.action_noise, args.action_noise >= 0, ">= 0"),
        ("--dart-noise", args.dart_noise, args.dart_noise >= 0, ">= 0"),
        ("--workers", args.workers, args.workers >= 1, ">= 1"),
    ):
        if not ok:
            return f"{flag} {value}: must be {allowed}"
    return None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--suite", required=True, help="suite name or 'all'")
    p.add_argument("--episodes", type=int, default=50, help="successful demos per task")
    p.add_argument("--out", default="data/", help="output directory (files go to OUT/<suite>/)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument(
        "--batch",
        type=int,
        default=None,
        help=f"vmapped slots (<= {MAX_VMAP}; default {DEFAULT_SHARED_BATCH})",
    )
    p.add_argument("--action-noise", type=float, default=0.01)
    p.add_argument(
        "--dart-noise",
        type=float,
        default=0.0,
        help="std of the executed, unrecorded DART perturbation (envs/collect.py CollectConfig)",
    )
    p.add_argument("--segment", type=int, default=10)
    p.add_argument("--tasks", nargs="*", default=None, help="only these tasks")
    p.add_argument("--overwrite", action="store_true", help="recollect complete tasks too")
    p.add_argument("--no-shared", action="store_true", help="force the generic per-task path")
    p.add_argument("--summary-json", default=None, help="also write the summary here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (for log files)")
    p.add_argument(
        "--workers",
        type=int,
        default=default_workers(),
        help="worker processes the tasks are split over (default: min(2, cores) = "
        f"{default_workers()}; 1 = collect in this process)",
    )
    return p


def main(
    argv: Sequence[str] | None = None,
    *,
    make_env: Callable | None = None,
    suites: dict[str, list[str]] | None = None,
) -> int:
    """The CLI. make_env / suites default to `envs.make` / `envs.SUITES` (tests pass a toy env;
    the workers of --workers > 1 are `python -m leevla_jax.data.collect`, i.e. always the defaults)."""
    p = build_parser()
    args = p.parse_args(argv)
    if suites is None:
        import envs

        suites = envs.SUITES
    bad = check_args(args, suites)
    if bad:  # one line, before anything is compiled
        print(f"collect: {bad}", file=sys.stderr)
        return 2
    if args.workers > 1 and len(plan_workers(args.suite, args.tasks, suites, args.workers)[1]) > 1:
        return _main_parallel(args, suites)
    summary = collect_suite(
        args.suite,
        args.episodes,
        args.out,
        seed=args.seed,
        image_size=args.image_size,
        batch=args.batch,
        action_noise=args.action_noise,
        dart_noise=args.dart_noise,
        tasks=args.tasks,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        shared=False if args.no_shared else None,
        segment=args.segment,
        make_env=make_env,
        suites=suites,
    )
    print(format_summary(summary))
    if args.summary_json:
        write_summary(summary, args.summary_json)
    return 0 if all(t.complete for t in summary.tasks) else 1


def _main_parallel(args: argparse.Namespace, suites: dict[str, list[str]]) -> int:
    """--workers > 1. Exit code: 0 all complete, 1 some task INCOMPLETE (as single-process), 2 a
    worker failed (then no --summary-json is written: the collection is not whole)."""
    try:
        with terminate_on_sigterm():
            summary, failures = collect_parallel(args, suites)
    except KeyboardInterrupt:
        print("collect: interrupted; the workers were terminated", file=sys.stderr)
        return 130
    if summary is not None:
        print(format_summary(summary))
    for msg in failures:
        print(f"collect: {msg}", file=sys.stderr)
    if failures:
        print(
            "collect: the files the other workers wrote are complete; a rerun skips them",
            file=sys.stderr,
        )
        return 2
    if args.summary_json:
        write_summary(summary, args.summary_json)
    return 0 if all(t.complete for t in summary.tasks) else 1


if __name__ == "__main__":
    # Only effective before JAX initializes, i.e. when run as a script; a library caller sets it
    # itself (tests/conftest.py).
    from envs.xla import set_mjx_flag

    set_mjx_flag()
    sys.exit(main())
