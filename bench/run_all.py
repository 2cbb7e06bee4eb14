"""Every benchmark of the project in one run -> docs/BENCHMARKS.md: the driver (plans, run order,
merging, writing). The runners are bench/sections.py, the plots bench/plots.py, the document
bench/report_md.py.

    python -m bench [--quick] [--only losses,physics,...] [--checkpoint RUN_DIR]
                    [--metrics PATH/metrics.jsonl] [--doc docs/BENCHMARKS.md]
                    [--out-dir bench/results] [--merge]

`--merge` re-measures only the `--only` sections into the earlier run's results.json (the other
sections keep their figures; each section's line in the document says which run measured it).

Sections, in the order they run (each reuses the function of its own bench script):

  losses    bench/losses.py: P2P, MC, DPP, SDG forward / forward+backward; MC vs its two N×N×D
            matmuls (floor); our k-means vs scikit-learn. Shapes `mini` (+ `paper` in full mode).
  physics   bench/envs.py `bench_physics` at several batch sizes: raw `mjx.step` and the full
            `env.step` under vmap vs native `mujoco.rollout` (1 and 2 threads), same model,
            initial states and controls -> the throughput-vs-batch plot.
  render    bench/render.py on the goal scene: renderer frames/s vs native `mj_multiRay`.
  collect   bench/data.py `bench_collect`: a scaled-down real collection, extrapolated to the
            goal suite's 10 × 50 demos.
  loader    bench/data.py `bench_loader` at the train batch size, compared with the train step.
  train     bench/torch_train_step.py: JAX train step vs PyTorch eager (parity mirror), `mini`.
  eval      bench/eval.py: jitted vs Python-loop evaluator, and one full goal suite.
  curves    loss curves of a `mini` run's metrics.jsonl (plot only).

Every figure is a median (min–max) over repeats; every ratio compares two measurements of the
same run (the machine is shared, absolute times move with its load: the load average before and
after is recorded). A section that fails is reported as failed in the document, the others still
run. `--quick` = tiny shapes / few repeats (seconds to a few minutes per section): a smoke test of
the machinery, not figures to quote.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import shlex
import sys
import time
import traceback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
# This process measures physics, so it takes the physics processes' flag (SPEC §9, before JAX
# starts). train.py trains WITHOUT it: the train section runs bench/torch_train_step.py in its own
# process, without the flag and on the scale's CPU devices, as train.py trains (bench/sections.py).
from envs.xla import set_mjx_flag  # noqa: E402
from leevla_jax import fileio  # noqa: E402

set_mjx_flag()

from bench.plots import plot_curves, plot_physics  # noqa: E402
from bench.report_md import markdown, section_ok  # noqa: E402
from bench.sections import RUNNERS, machine_facts  # noqa: E402

SECTIONS = ("losses", "physics", "render", "peer", "collect", "loader", "train", "eval", "curves")
# Run order: the headline comparisons first, so that an interrupted run still has them (the
# document is rewritten after every section); the document keeps the SECTIONS order.
RUN_ORDER = ("curves", "train", "eval", "physics", "render", "peer", "loader", "losses", "collect")

# Sizes per mode. quick: smoke test; full: the recorded figures (~30 min on the shared 2-core
# machine at load average ~8; sized down so that it fits next to the other engineers' jobs).
PLANS = {
    "quick": {
        "losses": dict(shapes=("mini",), repeats=2),
        "physics": dict(batches=(8, 16), control_steps=2, repeats=2),
        "render": dict(batch=8, size=64, repeats=2),
        "peer": dict(steps=3, repeats=1, batches=(2,)),
        "collect": dict(tasks_n=1, episodes=2),
        "loader": dict(tasks=2, demos=2, frames=60, steps=10, repeats=1, stream_cache_mb=1),
        "train": dict(batch_size=2, repeats=2, scale="tiny", tokens=16),
        "eval": dict(batch=4, repeats=1, py_episodes=1, py_steps=20, full_suite=False),
    },
    "full": {
        "losses": dict(shapes=("mini", "paper"), repeats=5),
        "physics": dict(batches=(16, 64, 128), control_steps=5, repeats=2),
        "render": dict(batch=64, size=64, repeats=3),
        "peer": dict(steps=40, repeats=3, batches=(1, 128)),
        "collect": dict(tasks_n=0, episodes=2),  # all 10 tasks (their lengths differ 2x)
        "loader": dict(tasks=10, demos=10, frames=120, steps=50, repeats=3, stream_cache_mb=64),
        "train": dict(batch_size=16, repeats=3, scale="mini", tokens=48),
        "eval": dict(batch=128, repeats=1, py_episodes=2, py_steps=0, full_suite=False),
    },
}


def run(args) -> dict:
    mode = "quick" if args.quick else "full"
    plan = PLANS[mode]
    sections = [s.strip() for s in args.only.split(",")] if args.only else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise SystemExit(f"--only: unknown sections {unknown}; valid: {', '.join(SECTIONS)}")
    os.makedirs(args.out_dir, exist_ok=True)
    started = datetime.datetime.now(datetime.timezone.utc)
    report = {
        "mode": mode,
        "command": args.command,
        "sections": sections,
        "started": started.strftime("%Y-%m-%d %H:%M:%S"),
        "load_before": os.getloadavg(),
        "machine": machine_facts(),
        "results": {},
        "section_s": {},
        "plots": {},
    }
    if args.merge:
        report = merged_report(report, os.path.join(args.out_dir, "results.json"))
    else:
        report["sections"] = [s for s in SECTIONS if s in sections]
    for sec in sorted(sections, key=RUN_ORDER.index):
        print(f"[bench] {sec} ...", flush=True)
        report.setdefault("section_runs", {})[sec] = {
            "command": args.command,
            "started": report["started"],
            "load_before": list(os.getloadavg()),
        }
        t0 = time.perf_counter()
        try:
            report["results"][sec] = RUNNERS[sec](plan.get(sec, {}), args)
        except Exception as e:  # one failing benchmark must not hide the others
            traceback.print_exc()
            report["results"][sec] = {"error": f"{type(e).__name__}: {e}"}
        report["section_s"][sec] = time.perf_counter() - t0
        print(f"[bench] {sec}: {report['section_s'][sec]:.0f} s", flush=True)
        write_outputs(report, args, final=False)
    write_outputs(report, args, final=True)
    return report


def merged_report(new: dict, path: str) -> dict:
    """--merge: an earlier run's report (results.json) whose sections this run re-measures; the
    other sections keep their figures, and every section keeps who measured it and when
    (`section_runs`, shown in its heading line)."""
    if not os.path.isfile(path):
        raise SystemExit(f"--merge: no earlier results at {path}")
    with open(path) as fh:
        old = json.load(fh)
    if old.get("mode") != new["mode"]:
        raise SystemExit(f"--merge: {path} is a {old.get('mode')} run, this one is {new['mode']}")
    runs = old.get("section_runs") or {}
    for sec in old["sections"]:
        runs.setdefault(
            sec,
            {
                "command": old["command"],
                "started": old["started"],
                "load_before": old["load_before"],
            },
        )
    merged = dict(
        old,
        section_runs=runs,
        command=new["command"],
        machine=new["machine"],
        merged_into=old.get("merged_into", old["started"]),
        remeasured=new["sections"],
    )
    merged["sections"] = [s for s in SECTIONS if s in old["sections"] or s in new["sections"]]
    merged["started"], merged["load_before"] = new["started"], new["load_before"]
    return merged


def write_outputs(report, args, final: bool, stamp: bool = True):
    """Plots, docs/BENCHMARKS.md and results.json from what has run so far (stamp=False keeps
    the report's own end time and load average: re-rendering an earlier run)."""
    doc_dir = os.path.dirname(os.path.abspath(args.doc))
    rel = lambda p: os.path.relpath(p, doc_dir)
    if section_ok(report["results"], "physics"):
        p = plot_physics(
            report["results"]["physics"], os.path.join(args.out_dir, "physics_throughput.png")
        )
        if p:
            report["plots"]["physics"] = rel(p)
    if section_ok(report["results"], "curves"):
        p = plot_curves(
            report["results"]["curves"], os.path.join(args.out_dir, "mini_loss_curves.png")
        )
        if p:
            report["plots"]["curves"] = rel(p)
    if stamp:
        finished = datetime.datetime.now(datetime.timezone.utc)
        started = datetime.datetime.strptime(report["started"], "%Y-%m-%d %H:%M:%S").replace(
            tzinfo=datetime.timezone.utc
        )
        report["finished"] = finished.strftime("%Y-%m-%d %H:%M:%S") + (
            "" if final else " (running)"
        )
        report["wall_s"] = (finished - started).total_seconds()
        report["load_after"] = os.getloadavg()
    text = markdown(report)
    fileio.write_text(args.doc, text)
    raw = dict(report)
    if section_ok(raw["results"], "curves"):  # the curve's rows are in the run's own metrics.jsonl
        raw["results"] = dict(
            raw["results"],
            curves={k: v for k, v in raw["results"]["curves"].items() if k != "rows"},
        )
    results = json.dumps(raw, indent=1, default=str)  # default=str: paths, numpy scalars
    fileio.write_text(os.path.join(args.out_dir, "results.json"), results)
    if final:
        print(f"[bench] wrote {args.doc} and {os.path.join(args.out_dir, 'results.json')}")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny shapes, few repeats (smoke test)")
    ap.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="run folder for the eval benchmark "
        "(default: a fresh mini policy; the speed does not depend on the weights)",
    )
    ap.add_argument(
        "--robosuite-python",
        default=None,
        help="peer: the interpreter of robosuite's own venv (default .venv-robosuite/bin/python)",
    )
    ap.add_argument("--full-suite", action="store_true", help="eval: run the whole goal suite")
    ap.add_argument("--metrics", default=None, help="metrics.jsonl of a mini run (loss curves)")
    ap.add_argument("--doc", default=os.path.join(ROOT, "docs", "BENCHMARKS.md"))
    ap.add_argument("--out-dir", default=os.path.join(ROOT, "bench", "results"))
    ap.add_argument(
        "--merge",
        action="store_true",
        help="re-measure --only's sections into the existing --out-dir/results.json",
    )
    ap.add_argument(
        "--from-json",
        default=None,
        metavar="RESULTS_JSON",
        help="only rewrite --doc from the raw results of an earlier run",
    )
    args = ap.parse_args(argv)
    if args.from_json:
        return rerender(args.from_json, args)
    args.command = "python -m bench " + " ".join(shlex.quote(a) for a in argv)
    return run(args)


def rerender(path: str, args) -> dict:
    """Rewrite the document (and plots) from an earlier run's results.json (same figures; the
    loss-curve rows are not stored there, the existing curve plot is kept)."""
    with open(path) as fh:
        report = json.load(fh)
    args.out_dir = os.path.dirname(os.path.abspath(path))
    write_outputs(report, args, final=True, stamp=False)
    return report


if __name__ == "__main__":
    main()
