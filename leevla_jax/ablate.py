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

Every (row, training seed) is one run folder `OUT/<row>-s<seed>`: `train.py --eval-episodes 0`,
then `eval.py` (the jitted evaluator, one evaluation seed), then the held-out action L1
(`evaluation.heldout`: Eq. l1_loss on `--heldout-demos` fresh expert demos per task, collected
once with seed 1 into `--heldout`; a dense companion of success, which is coarse and noisy at this
compute). The CLIs run as subprocesses of this one, so each run starts with a clean JAX process
(memory, compile caches) and the study can be killed and rerun: a run whose `eval/results.json`
exists is not trained or evaluated again, one whose `eval/heldout.json` exists is not measured
again, and a run folder without results is resumed (`--resume`). The training demonstrations
are collected once (train.py's cache under --data) and shared by all rows. The seconds each step
took are kept in `OUT/study.json` (the budget line of the doc).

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
    "baseline": "baseline (OFT)",
    "p2p": "+P2P",
    "p2p_mc": "+P2P +MC",
    "p2p_mc_dpp": "+P2P +MC +DPP",
    "full": "full (+SDG)",
    "p2p_no_reorder": "+P2P w/o reorder",
    "full_no_alpha": "full w/o α",
}
# SPEC §10: the paper's LIBERO-Goal ablation at LEEVLA-mini (averages only).
PAPER_GOAL = {
    "baseline": 94.8,
    "p2p": 95.2,
    "p2p_mc": 95.6,
    "p2p_mc_dpp": 96.3,
    "full": 97.0,
    "p2p_no_reorder": 94.7,
    "full_no_alpha": 95.8,
}
TABLES = (
    (
        "Table 4: components, added one at a time",
        ("baseline", "p2p", "p2p_mc", "p2p_mc_dpp", "full"),
        "baseline",
    ),
    (
        "Table 5: P2P with and without prototype-to-periphery reordering",
        ("p2p_no_reorder", "p2p"),
        "p2p_no_reorder",
    ),
    ("Table 6: the α floor of the DGDP weight", ("full_no_alpha", "full"), "full_no_alpha"),
)
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HELDOUT_SEED = 1  # the training demos are collected with seed 0 (train.py)
STUDY = "study.json"


def run_name(row: str, seed: int) -> str:
    return f"{row}-s{seed}"


def train_command(row: str, seed: int, args) -> list[str]:
    cmd = [
        sys.executable,
        os.path.join(REPO, "train.py"),
        "--scale",
        args.scale,
        "--suite",
        args.suite,
        "--data",
        args.data,
        "--seed",
        str(seed),
        "--out",
        os.path.join(args.out, run_name(row, seed)),
        "--eval-episodes",
        "0",
        "--no-progress",
    ]
    if args.steps:
        cmd += ["--steps", str(args.steps)]
    return cmd + [f"--no-{flag}" for flag in ROWS[row]]


def eval_command(row: str, seed: int, args) -> list[str]:
    run = os.path.join(args.out, run_name(row, seed))
    return [
        sys.executable,
        os.path.join(REPO, "eval.py"),
        "--checkpoint",
        run,
        "--suite",
        args.suite,
        "--episodes",
        str(args.episodes),
        "--seeds",
        "1",
        "--videos",
        "0",
        "--out",
        os.path.join(run, "eval"),
        "--no-progress",
    ]


def _read_json(path: str):
    with open(path) as fh:
        return json.load(fh)


def heldout_dir(args) -> str:
    return args.heldout or os.path.join(args.data, "heldout")


def collect_heldout_command(args) -> list[str]:
    from leevla_jax.config import get_scale

    return [
        sys.executable,
        "-m",
        "leevla_jax.data.collect",
        "--suite",
        args.suite,
        "--episodes",
        str(args.heldout_demos),
        "--out",
        heldout_dir(args),
        "--seed",
        str(HELDOUT_SEED),
        "--image-size",
        str(get_scale(args.scale).image_size),
        "--batch",
        "64",
    ]


def heldout_command(row: str, seed: int, args) -> list[str]:
    run = os.path.join(args.out, run_name(row, seed))
    return [
        sys.executable,
        "-m",
        "leevla_jax.evaluation.heldout",
        "--checkpoint",
        run,
        "--data",
        os.path.join(heldout_dir(args), args.suite),
        "--out",
        os.path.join(run, "eval", "heldout.json"),
    ]


def load_study(out: str) -> dict:
    """OUT/study.json: {"invocations": [argv strings], "runs": {run: {"<step>_s": seconds}}}."""
    path = os.path.join(out, STUDY)
    study = _read_json(path) if os.path.isfile(path) else {}
    study.setdefault("invocations", [])
    study.setdefault("runs", {})
    return study


def update_study(out: str, change) -> None:
    study = load_study(out)
    change(study)
    fileio.write_json(os.path.join(out, STUDY), study)


def record_time(out: str, run: str, step: str, seconds: float) -> None:
    """Adds to the step's seconds: over all invocations the study's record is the time it cost
    (a resumed training, a collection that only found its files complete)."""

    def add(study):
        times = study["runs"].setdefault(run, {})
        times[f"{step}_s"] = round(times.get(f"{step}_s", 0.0) + seconds, 1)

    update_study(out, add)


def run_step(name: str, step: str, cmd: list[str], args, log) -> None:
    log(f"{name}: {step}: {' '.join(cmd)}")
    t0 = time.perf_counter()
    with open(os.path.join(args.out, f"{name}.{step}.log"), "w") as fh:
        rc = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    if rc != 0:
        raise SystemExit(f"ablate: {step} of {name} failed (exit {rc}); see {fh.name}")
    record_time(args.out, name, step, time.perf_counter() - t0)


def run_one(row: str, seed: int, args, log) -> None:
    name = run_name(row, seed)
    run = os.path.join(args.out, name)
    t0 = time.perf_counter()
    if os.path.isfile(os.path.join(run, "eval", "results.json")):
        log(f"{name}: trained and evaluated already")
    else:
        cmd = train_command(row, seed, args)
        if os.path.isfile(os.path.join(run, "config.json")):
            cmd.append("--resume")
        run_step(name, "train", cmd, args, log)
        run_step(name, "eval", eval_command(row, seed, args), args, log)
    if not os.path.isfile(os.path.join(run, "eval", "heldout.json")):
        run_step(name, "heldout", heldout_command(row, seed, args), args, log)
    log(f"{name}: {time.perf_counter() - t0:.0f} s")


# --------------------------------------------------------------------------------------------
# Aggregation and the table
# --------------------------------------------------------------------------------------------


def load_results(out: str, suite: str) -> dict[str, list[dict]]:
    """row -> the suite entries of every `OUT/<row>-s<seed>/eval/results.json` that exists, in
    seed order, each with its run folder (`run`) and, when measured, `heldout` (heldout.json)."""
    found = {}
    names = sorted(os.listdir(out)) if os.path.isdir(out) else []
    for row in ROWS:
        seeds = sorted(
            int(n[len(row) + 2 :])
            for n in names
            if n.startswith(row + "-s") and n[len(row) + 2 :].isdigit()
        )
        for seed in seeds:
            run = os.path.join(out, run_name(row, seed))
            path = os.path.join(run, "eval", "results.json")
            if os.path.isfile(path):
                entry = dict(_read_json(path)["suites"][suite], run=run)
                heldout = os.path.join(run, "eval", "heldout.json")
                if os.path.isfile(heldout):
                    entry["heldout"] = _read_json(heldout)
                found.setdefault(row, []).append(entry)
    return found


def aggregate(entries: list[dict]) -> dict:
    """Mean ± std over training seeds of the suite average and of each task; `episodes` = all
    episodes behind the mean."""
    tasks = list(entries[0]["tasks"])
    for e in entries[1:]:
        if list(e["tasks"]) != tasks:
            raise ValueError(
                f"runs of one row evaluated different tasks: {tasks} vs {list(e['tasks'])}"
            )
    avg = [e["success"] for e in entries]
    per_task = {t: [e["tasks"][t]["success"] for e in entries] for t in tasks}
    mean = lambda xs: sum(xs) / len(xs)
    std = lambda xs: math.sqrt(sum((x - mean(xs)) ** 2 for x in xs) / len(xs))
    row = {
        "seeds": len(entries),
        "episodes": sum(e["episodes"] for e in entries),
        "success": mean(avg),
        "std": std(avg),
        "tasks": {t: mean(v) for t, v in per_task.items()},
        "instructions": {t: entries[0]["tasks"][t]["instruction"] for t in tasks},
    }
    if all("heldout" in e for e in entries):
        l1 = [e["heldout"]["l1"] for e in entries]
        row.update(l1=mean(l1), l1_std=std(l1), l1_values=l1)
    return row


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


def pooled_l1_seed_std(rows: dict[str, dict]) -> float | None:
    """Seed-to-seed standard deviation of the held-out L1, pooled over the rows with >= 2
    training seeds (sample variance, one shared estimate: the rows train the same model on the
    same data, so their seed spreads are assumed alike). None when no row has two seeds."""
    ss, dof = 0.0, 0
    for r in rows.values():
        values = r.get("l1_values", [])
        if len(values) > 1:
            m = sum(values) / len(values)
            ss += sum((v - m) ** 2 for v in values)
            dof += len(values) - 1
    return math.sqrt(ss / dof) if dof else None


def l1_noise_floor(a: dict, b: dict, seed_std: float) -> float:
    """Two standard errors of the difference of two rows' mean held-out L1 from the pooled
    seed spread. All rows are measured on the same held-out demos, so the demos' own sampling
    error is common to both and left out: what separates rows is training-seed noise."""
    return 2.0 * seed_std * math.sqrt(1 / a["seeds"] + 1 / b["seeds"])


def ablation_markdown(rows: dict[str, dict], meta: dict) -> str:
    lines = [
        "# Ablation study (paper Tables 4–6) at `%s` scale, suite `%s`"
        % (meta["scale"], meta["suite"]),
        "",
    ]
    lines += [
        f"Commands (every invocation of the study, in order): {meta['command']}",
        "",
        f"Schedule: {meta['schedule']}",
        "",
        "Success in %, mean ± std over training seeds (each run evaluated on "
        f"{meta['episodes']} episodes per task, one evaluation seed). The paper's numbers are "
        "LEEVLA-mini on LIBERO-Goal (SPEC §10): other scenes, a pretrained 0.5 B backbone and "
        "far longer training, so only the direction of the differences is comparable. "
        '"Δ" is the difference to the table\'s reference row; it is *inside the noise* '
        "when |Δ| is below two standard errors of the difference (the larger of the "
        "binomial and the seed-to-seed error of each row, `leevla_jax.ablate.noise_floor`).",
        "",
        '"Held-out L1" is the training loss Eq. (l1_loss) of the final checkpoint on fresh '
        "expert demonstrations never trained on (`leevla_jax.evaluation.heldout`, "
        f"{meta.get('heldout', 'see the driver')}); lower is better. Its difference is "
        "inside the noise when below two standard errors from the training-seed spread "
        "pooled over the rows run with several seeds (`l1_noise_floor`); "
        '"?" where no row has two seeds.',
        "",
    ]
    if meta.get("budget"):
        lines += [f"Budget: {meta['budget']}", ""]
    lines += [
        "This file is written by the driver; what the figures mean is discussed in "
        'docs/RESULTS.md ("The ablation study").',
        "",
    ]
    any_row = next(iter(rows.values()), None)
    if any_row is None:
        return "\n".join(lines + ["No run has finished yet."]) + "\n"
    tasks = list(any_row["tasks"])
    seed_std = pooled_l1_seed_std(rows)
    if seed_std is not None:
        lines += [f"Pooled training-seed std of the held-out L1: {seed_std:.4f}.", ""]
    lines += [
        "Instructions: "
        + "; ".join(f'I{i + 1} = "{any_row["instructions"][t]}"' for i, t in enumerate(tasks)),
        "",
    ]
    for title, names, ref in TABLES:
        lines += [
            f"## {title}",
            "",
            "| method | "
            + " | ".join(f"I{i + 1}" for i in range(len(tasks)))
            + " | Avg (ours) | seeds | Δ | inside noise? | held-out L1 | L1 Δ "
            "| inside noise? | Avg (paper) |",
            "|" + "---|" * (len(tasks) + 9),
        ]
        for name in names:
            r = rows.get(name)
            paper = f"{PAPER_GOAL[name]:.1f}"
            if r is None:
                lines.append(
                    f"| {LABELS[name]} | "
                    + " | ".join("—" for _ in tasks)
                    + f" | not run | 0 | | | | | | {paper} |"
                )
                continue
            cells = " | ".join(f"{100 * r['tasks'][t]:.0f}" for t in tasks)
            delta, noise = "", ""
            if name != ref and ref in rows:
                d = r["success"] - rows[ref]["success"]
                delta = f"{100 * d:+.1f}"
                noise = "yes" if abs(d) < noise_floor(r, rows[ref]) else "no"
            l1, l1_delta, l1_noise = "", "", ""
            if "l1" in r:
                spread = "" if r["seeds"] < 2 else f" ± {r['l1_std']:.4f}"
                l1 = f"{r['l1']:.4f}{spread}"
                if name != ref and "l1" in rows.get(ref, {}):
                    d = r["l1"] - rows[ref]["l1"]
                    l1_delta = f"{d:+.4f}"
                    l1_noise = (
                        "?"
                        if seed_std is None
                        else "yes"
                        if abs(d) < l1_noise_floor(r, rows[ref], seed_std)
                        else "no"
                    )
            lines.append(
                f"| {LABELS[name]} | {cells} | {100 * r['success']:.1f} ± "
                f"{100 * r['std']:.1f} | {r['seeds']} | {delta} | {noise} | {l1} | "
                f"{l1_delta} | {l1_noise} | {paper} |"
            )
        lines.append("")
    return "\n".join(lines)


def study_meta(args, found: dict[str, list[dict]], study: dict) -> dict:
    """The doc's header, from the run folders and OUT/study.json rather than from this
    invocation (a study is often run in several invocations, e.g. more seeds for some rows)."""
    steps = set()
    for entries in found.values():
        for e in entries:
            cfg = os.path.join(e["run"], "config.json")
            if os.path.isfile(cfg):
                steps.add(_read_json(cfg)["train"]["steps"])
    seeds = ", ".join(f"{row} {len(e)}" for row, e in found.items())
    per_task = {e["episodes"] // max(len(e["tasks"]), 1) for es in found.values() for e in es}
    seconds = sum(v for run in study["runs"].values() for v in run.values())
    commands = "; ".join(f"`{c}`" for c in study["invocations"]) or "(not recorded)"
    return {
        "scale": args.scale,
        "suite": args.suite,
        "episodes": "/".join(str(n) for n in sorted(per_task)) or "?",
        "command": commands,
        "schedule": f"{len(found)} rows; training seeds per row: {seeds or 'none'}; "
        f"training steps per run: {', '.join(map(str, sorted(steps))) or '?'}",
        "heldout": f"{args.heldout_demos} demos per task collected with seed {HELDOUT_SEED} "
        f"into {heldout_dir(args)}",
        "budget": f"{seconds / 60:.1f} min of step time spent over all invocations (collection "
        "of the held-out demos, training, evaluation and held-out L1 of every run; "
        f"`{os.path.join(args.out, STUDY)}`)"
        if seconds
        else "",
    }


def parse_args(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scale", default="mini")
    p.add_argument("--suite", default="goal")
    p.add_argument("--seeds", type=int, default=1, help="training seeds 0..N-1 per row")
    p.add_argument(
        "--rows", default=",".join(ROWS), help="comma-separated subset of " + ", ".join(ROWS)
    )
    p.add_argument(
        "--steps", type=int, default=None, help="training steps per run (default: the scale's)"
    )
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes per task")
    p.add_argument("--data", default="data")
    p.add_argument(
        "--heldout",
        default=None,
        help="held-out demos (default DATA/heldout; collected if missing)",
    )
    p.add_argument("--heldout-demos", type=int, default=5, help="held-out demos per task")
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
    if args.seeds < 1 or args.episodes < 1 or args.heldout_demos < 2:
        print("ablate: --seeds and --episodes must be >= 1, --heldout-demos >= 2", file=sys.stderr)
        return 2
    seeds = range(args.seeds)
    if args.dry_run:
        print(" ".join(collect_heldout_command(args)))
        for row in rows:
            for s in seeds:
                for cmd in (train_command, eval_command, heldout_command):
                    print(" ".join(cmd(row, s, args)))
        return 0
    os.makedirs(args.out, exist_ok=True)
    log_path = os.path.join(args.out, "ablate.log")

    def log(msg):
        line = f"[{time.strftime('%H:%M:%S')}] {msg}"
        print(line, flush=True)
        with open(log_path, "a") as fh:
            fh.write(line + "\n")

    command = "python -m leevla_jax.ablate " + " ".join(argv if argv is not None else sys.argv[1:])
    if not args.table_only:
        update_study(args.out, lambda st: st["invocations"].append(command))
        t0 = time.perf_counter()
        run_step("heldout-demos", "collect", collect_heldout_command(args), args, log)
        for s in seeds:  # seed-major: a stopped study has every row at the same seed count
            for row in rows:
                run_one(row, s, args, log)
        log(f"study: {time.perf_counter() - t0:.0f} s")
    found = load_results(args.out, args.suite)
    table = {row: aggregate(entries) for row, entries in found.items()}
    study = load_study(args.out)
    fileio.write_text(args.doc, ablation_markdown(table, study_meta(args, found, study)))
    log(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
