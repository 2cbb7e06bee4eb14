"""Evaluation in worker processes (issue 19): wall time of `python eval.py` with `--workers 1`
and `--workers N`, whole commands (start-up, compile and rollout: what a user waits for), in
the same run, alternating so that changes of the machine's load hit both.

    python -m bench.eval_workers --checkpoint RUN [--suite goal] [--episodes 10] [--seeds 1]
                                 [--workers 1 2] [--repeats 1] [--json OUT]

Reports per worker count the median wall seconds, episodes/min, the speed-up over the first
count, and how many episodes' outcomes (success per task, seed, episode) differ from the first
count's: the same initial states and act keys, so only the last-bit rounding of another compiled
batch shape can change one (docs/EVALUATION.md, "Worker processes").
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from leevla_jax import fileio  # noqa: E402


def run_eval(checkpoint: str, suite: str, episodes: int, seeds: int, workers: int, out: str):
    """-> (wall seconds, {task: outcomes [seeds][episodes]}) of one eval.py command."""
    cmd = [
        sys.executable,
        os.path.join(ROOT, "eval.py"),
        "--checkpoint",
        checkpoint,
        "--suite",
        suite,
        "--episodes",
        str(episodes),
        "--seeds",
        str(seeds),
        "--videos",
        "0",
        "--workers",
        str(workers),
        "--no-progress",
        "--out",
        out,
    ]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-3000:]}")
    with open(os.path.join(out, "results.json")) as f:
        tasks = json.load(f)["suites"][suite]["tasks"]
    return seconds, {t: v["outcomes"] for t, v in tasks.items()}


def differing(a: dict, b: dict) -> int:
    return sum(x != y for t in a for ra, rb in zip(a[t], b[t]) for x, y in zip(ra, rb))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, help="a run folder written by train.py")
    p.add_argument("--suite", default="goal")
    p.add_argument("--episodes", type=int, default=10, help="episodes per task and seed")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--json", default=None, help="write the figures here")
    args = p.parse_args(argv)
    if any(w < 1 for w in args.workers) or args.repeats < 1:
        p.error("--workers and --repeats must be >= 1")
    seconds = {w: [] for w in args.workers}
    outcomes = {}
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_eval_workers_") as tmp:
        for r in range(args.repeats):
            for w in args.workers:
                s, o = run_eval(
                    args.checkpoint,
                    args.suite,
                    args.episodes,
                    args.seeds,
                    w,
                    os.path.join(tmp, f"w{w}_r{r}"),
                )
                seconds[w].append(s)
                outcomes.setdefault(w, o)
                print(f"workers {w}, repeat {r}: {s:.1f} s", file=sys.stderr, flush=True)
    first = args.workers[0]
    episodes = sum(len(row) for rows in outcomes[first].values() for row in rows)
    rows = {}
    for w in args.workers:
        med = statistics.median(seconds[w])
        rows[str(w)] = {
            "seconds": seconds[w],
            "median_s": round(med, 1),
            "episodes_per_min": round(episodes / med * 60, 1),
            "speedup": round(statistics.median(seconds[first]) / med, 2),
            "differing_episodes": differing(outcomes[first], outcomes[w]),
        }
    res = {
        "command": "python -m bench.eval_workers " + " ".join(argv or sys.argv[1:]),
        "suite": args.suite,
        "episodes": episodes,
        "load_average_before": round(load_before, 2),
        "load_average_after": round(os.getloadavg()[0], 2),
        "workers": rows,
    }
    print(json.dumps(res, indent=1))
    if args.json:
        fileio.write_json(args.json, res)
    return res


if __name__ == "__main__":
    main()
