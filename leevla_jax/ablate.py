"""The paper's ablation study (Tables 4-6) at a small scale: train and evaluate every row.

    python -m leevla_jax.ablate --scale mini --suite goal --seeds 2

Rows (each is `train.py` with ablation switches, SPEC §2; `dpp`/`sdg` only weight P2P, so they
are added on top of P2P+MC as the paper does):

    Table 4  baseline          OFT recipe alone: --no-p2p --no-mc --no-dpp --no-sdg
             +P2P              --no-mc --no-dpp --no-sdg
             +P2P+MC           --no-dpp --no-sdg
             +P2P+MC+DPP       --no-sdg
             full (+SDG)       (no switch)
    Table 5  +P2P w/o reorder  --no-mc --no-dpp --no-sdg --no-reorder   (vs +P2P)
    Table 6  full w/o alpha    --no-alpha                               (vs full)

Every (row, training seed) is one run folder `OUT/<row>-s<seed>`: `train.py --eval-episodes 0`
then `eval.py` (the jitted evaluator, one evaluation seed). The two CLIs run as subprocesses of
this one, so each run starts with a clean JAX process (memory, compile caches) and the study can
be killed and rerun: a run whose `eval/results.json` exists is not trained again, and a run
folder without it is resumed (`--resume`). The demonstrations are collected once (train.py's
cache under --data) and shared by all rows.

`docs/ABLATION.md` is rewritten from whatever results exist: per instruction I1..I10 and the
average, mean ± std over training seeds, beside the paper's LIBERO-Goal numbers (SPEC §10), and
for each comparison whether the difference is inside the noise (see `noise_floor`).

This needs a source checkout: train.py and eval.py sit at the repository root, next to this
package.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time

from leevla_jax import fileio

ROWS: dict[str, tuple[str, ...]] = {
    "baseline": ("p2p", "mc", "dpp", "sdg"),
    "p2p": ("mc", "dpp", "sdg"),
    "p2p_mc": ("dpp", "sdg"),
    "p2p_mc_dpp": ("sdg",),
    "full": (),
    "p2p_no_reorder": ("mc", "dpp", "sdg", "reorder"),
    "full_no_alpha": ("alpha",),
}
LABELS = {
    "baseline": "baseline (OFT)", "p2p": "+P2P", "p2p_mc": "+P2P +MC",
    "p2p_mc_dpp": "+P2P +MC +DPP", "full": "full (+SDG)", "p2p_no_reorder": "+P2P w/o reorder",
    "full_no_alpha": "full w/o α",
}
# SPEC §10: the paper's LIBERO-Goal ablation at LEEVLA-mini (averages only).
PAPER_GOAL = {"baseline": 94.8, "p2p": 95.2, "p2p_mc": 95.6, "p2p_mc_dpp": 96.3, "full": 97.0,
              "p2p_no_reorder": 94.7, "full_no_alpha": 95.8}
TABLES = (
    ("Table 4: components, added one at a time",
     ("baseline", "p2p", "p2p_mc", "p2p_mc_dpp", "full"), "baseline"),
    ("Table 5: P2P with and without prototype-to-periphery reordering",
     ("p2p_no_reorder", "p2p"), "p2p_no_reorder"),
    ("Table 6: the α floor of the DGDP weight", ("full_no_alpha", "full"), "full_no_alpha"),
)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run_name(row: str, seed: int) -> str:
    return f"{row}-s{seed}"


def train_command(row: str, seed: int, args) -> list[str]:
    cmd = [sys.executable, os.path.join(REPO, "train.py"), "--scale", args.scale,
           "--suite", args.suite, "--data", args.data, "--seed", str(seed),
           "--out", os.path.join(args.out, run_name(row, seed)), "--eval-episodes", "0",
           "--no-progress"]
    if args.steps:
        cmd += ["--steps", str(args.steps)]
    return cmd + [f"--no-{flag}" for flag in ROWS[row]]


def eval_command(row: str, seed: int, args) -> list[str]:
    run = os.path.join(args.out, run_name(row, seed))
    return [sys.executable, os.path.join(REPO, "eval.py"), "--checkpoint", run, "--suite",
            args.suite, "--episodes", str(args.episodes), "--seeds", "1", "--videos", "0",
            "--out", os.path.join(run, "eval"), "--no-progress"]


def run_one(row: str, seed: int, args, log) -> None:
    run = os.path.join(args.out, run_name(row, seed))
    if os.path.isfile(os.path.join(run, "eval", "results.json")):
        log(f"{run_name(row, seed)}: done already")
        return
    cmd = train_command(row, seed, args)
    if os.path.isfile(os.path.join(run, "config.json")):
        cmd.append("--resume")
    t0 = time.perf_counter()
    for step, c in (("train", cmd), ("eval", eval_command(row, seed, args))):
        log(f"{run_name(row, seed)}: {step}: {' '.join(c)}")
        with open(os.path.join(args.out, f"{run_name(row, seed)}.{step}.log"), "w") as fh:
            rc = subprocess.call(c, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
        if rc != 0:
            raise SystemExit(f"ablate: {step} of {run_name(row, seed)} failed (exit {rc}); see "
                             f"{fh.name}")
    log(f"{run_name(row, seed)}: {time.perf_counter() - t0:.0f} s")


# --------------------------------------------------------------------------------------------
# Aggregation and the table
# --------------------------------------------------------------------------------------------


def load_results(out: str, suite: str, seeds) -> dict[str, list[dict]]:
    """row -> the suite entries of the results.json files that exist (one per training seed)."""
    found = {}
    for row in ROWS:
        for seed in seeds:
            path = os.path.join(out, run_name(row, seed), "eval", "results.json")
            if os.path.isfile(path):
                with open(path) as fh:
                    entry = json.load(fh)["suites"][suite]
                found.setdefault(row, []).append(entry)
    return found


def aggregate(entries: list[dict]) -> dict:
    """Mean ± std over training seeds of the suite average and of each task; `episodes` = all
    episodes behind the mean."""
    tasks = list(entries[0]["tasks"])
    for e in entries[1:]:
        if list(e["tasks"]) != tasks:
            raise ValueError(f"runs of one row evaluated different tasks: {tasks} vs {list(e['tasks'])}")
    avg = [e["success"] for e in entries]
    per_task = {t: [e["tasks"][t]["success"] for e in entries] for t in tasks}
    mean = lambda xs: sum(xs) / len(xs)
    std = lambda xs: math.sqrt(sum((x - mean(xs)) ** 2 for x in xs) / len(xs))
    return {
        "seeds": len(entries), "episodes": sum(e["episodes"] for e in entries),
        "success": mean(avg), "std": std(avg),
        "tasks": {t: mean(v) for t, v in per_task.items()},
        "instructions": {t: entries[0]["tasks"][t]["instruction"] for t in tasks},
    }


def noise_floor(a: dict, b: dict) -> float:
    """Two standard errors of the difference of two rows' mean success. Each row's standard
    error is the larger of the binomial one, sqrt(p(1-p)/episodes), and the seed-to-seed one,
    std/sqrt(seeds - 1) (when there are >= 2 seeds); a difference below this is called "inside
    the noise"."""
    def se(r):
        p = min(max(r["success"], 0.0), 1.0)
        binom = math.sqrt(max(p * (1 - p), 0.25 / r["episodes"]) / r["episodes"])
        seed = r["std"] / math.sqrt(r["seeds"] - 1) if r["seeds"] > 1 else 0.0
        return max(binom, seed)
    return 2.0 * math.sqrt(se(a) ** 2 + se(b) ** 2)


def ablation_markdown(rows: dict[str, dict], meta: dict) -> str:
    lines = ["# Ablation study (paper Tables 4–6) at `%s` scale, suite `%s`" % (meta["scale"],
                                                                                meta["suite"]), ""]
    lines += [f"Command: `{meta['command']}`", "",
              f"Schedule: {meta['schedule']}", "",
              "Success in %, mean ± std over training seeds (each run evaluated on "
              f"{meta['episodes']} episodes per task, one evaluation seed). The paper's numbers are "
              "LEEVLA-mini on LIBERO-Goal (SPEC §10): other scenes, a pretrained 0.5 B backbone and "
              "far longer training, so only the direction of the differences is comparable. "
              "\"Δ\" is the difference to the table's reference row; it is *inside the noise* "
              "when |Δ| is below two standard errors of the difference (the larger of the "
              "binomial and the seed-to-seed error of each row, `leevla_jax.ablate.noise_floor`).", ""]
    any_row = next(iter(rows.values()), None)
    if any_row is None:
        return "\n".join(lines + ["No run has finished yet."]) + "\n"
    tasks = list(any_row["tasks"])
    lines += ["Instructions: " + "; ".join(f"I{i + 1} = \"{any_row['instructions'][t]}\""
                                            for i, t in enumerate(tasks)), ""]
    for title, names, ref in TABLES:
        lines += [f"## {title}", "",
                  "| method | " + " | ".join(f"I{i + 1}" for i in range(len(tasks)))
                  + " | Avg (ours) | seeds | Δ | inside noise? | Avg (paper) |",
                  "|" + "---|" * (len(tasks) + 6)]
        for name in names:
            r = rows.get(name)
            paper = f"{PAPER_GOAL[name]:.1f}"
            if r is None:
                lines.append(f"| {LABELS[name]} | " + " | ".join("—" for _ in tasks)
                             + f" | not run | 0 | | | {paper} |")
                continue
            cells = " | ".join(f"{100 * r['tasks'][t]:.0f}" for t in tasks)
            delta, noise = "", ""
            if name != ref and ref in rows:
                d = r["success"] - rows[ref]["success"]
                delta = f"{100 * d:+.1f}"
                noise = "yes" if abs(d) < noise_floor(r, rows[ref]) else "no"
            lines.append(f"| {LABELS[name]} | {cells} | {100 * r['success']:.1f} ± "
                         f"{100 * r['std']:.1f} | {r['seeds']} | {delta} | {noise} | {paper} |")
        lines.append("")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", default="mini")
    p.add_argument("--suite", default="goal")
    p.add_argument("--seeds", type=int, default=1, help="training seeds 0..N-1 per row")
    p.add_argument("--rows", default=",".join(ROWS), help="comma-separated subset of " + ", ".join(ROWS))
    p.add_argument("--steps", type=int, default=None, help="training steps per run (default: the scale's)")
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes per task")
    p.add_argument("--data", default="data")
    p.add_argument("--out", default="runs/ablation")
    p.add_argument("--doc", default=os.path.join(REPO, "docs", "ABLATION.md"))
    p.add_argument("--table-only", action="store_true", help="rewrite the doc from existing runs")
    p.add_argument("--dry-run", action="store_true", help="print the commands and exit")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    rows = [r for r in args.rows.split(",") if r]
    unknown = [r for r in rows if r not in ROWS]
    if unknown:
        print(f"ablate: unknown rows {unknown}; valid: {list(ROWS)}", file=sys.stderr)
        return 2
    if args.seeds < 1 or args.episodes < 1:
        print("ablate: --seeds and --episodes must be >= 1", file=sys.stderr)
        return 2
    seeds = range(args.seeds)
    if args.dry_run:
        for row in rows:
            for s in seeds:
                print(" ".join(train_command(row, s, args)))
                print(" ".join(eval_command(row, s, args)))
        return 0
    os.makedirs(args.out, exist_ok=True)
    log_path = os.path.join(args.out, "ablate.log")

    def log(msg):
        line = f"[{time.strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        with open(log_path, "a") as fh:
            fh.write(line + "\n")

    t0 = time.perf_counter()
    if not args.table_only:
        for s in seeds:  # seed-major: a stopped study has every row at the same seed count
            for row in rows:
                run_one(row, s, args, log)
    found = load_results(args.out, args.suite, seeds)
    table = {row: aggregate(entries) for row, entries in found.items()}
    steps = f"{args.steps} steps per run" if args.steps else f"the `{args.scale}` default steps"
    meta = {"scale": args.scale, "suite": args.suite, "episodes": args.episodes,
            "command": "python -m leevla_jax.ablate " + " ".join(argv if argv is not None else sys.argv[1:]),
            "schedule": f"{len(rows)} rows × {args.seeds} training seed(s), {steps}; "
                        f"this invocation took {time.perf_counter() - t0:.0f} s"}
    fileio.write_text(args.doc, ablation_markdown(table, meta))
    log(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
