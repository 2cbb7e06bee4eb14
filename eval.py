"""Evaluate a trained LEEVLA policy in closed loop, the LIBERO way (SPEC §7):

    python eval.py --checkpoint RUN_DIR --suite goal --episodes 50 --seeds 3 --out DIR

Writes DIR/results.json, DIR/results.md (the paper's table layout) and DIR/videos/.
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")  # SPEC §9, before JAX

import argparse  # noqa: E402
import sys  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="a run folder written by train.py")
    p.add_argument("--suite", default="goal", choices=["spatial", "object", "goal", "long", "all"])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1")
    p.add_argument("--videos", type=int, default=2, help="videos per task")
    p.add_argument("--out", default=None, help="default RUN_DIR/eval-<suite>")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)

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
        run = load_run(args.checkpoint)
    except RunDirError as e:
        print(f"eval.py: {e}", file=sys.stderr)
        return 2
    out = args.out or os.path.join(args.checkpoint, f"eval-{args.suite}")
    run_evaluation(run, suites, episodes=args.episodes, seeds=tuple(range(args.seeds)), out_dir=out,
                   videos_per_task=args.videos, progress=not args.no_progress)
    print(open(os.path.join(out, "results.md")).read())
    print(f"results: {out}/results.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
