"""The `mini` design search of docs/RESULTS.md: model variants trained for the same wall-clock
budget, ranked by held-out action L1 and goal success.

    python -m bench.design_search --out runs/design --minutes 8 --episodes 10 \
        --heldout HELDOUT/goal [--variants vit,conv_compact,conv4_compact]

Per variant: the train step is timed on its own (`bench.bench_train_step`, no MJX flag, as
train.py trains), its step count set to fill `--minutes` of training, then `train.py
--model-config` (the goal cache under --data, shared by all variants of one resolution:
train.py reads `DataConfig.folder`/goal: DATA/<size>px/goal, DATA/<size>px-dart<std>/goal with
--dart-noise),
the held-out L1 (`evaluation.heldout`) and `eval.py` on evaluation seeds 100+ (the headline
uses 0..2). Each phase runs as a subprocess and is skipped when its output exists, so the
search can be killed and rerun. `OUT/design.json` collects every variant's figures; `--table`
prints the Markdown table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys

from leevla_jax import fileio
from leevla_jax.config import MINI_VIT, ConvTowerConfig, ModelConfig, VisionConfig, config_to_dict

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FIRST_EVAL_SEED = 100

_VIT = MINI_VIT  # the sessions 1-5 `mini`
_CONV = VisionConfig(
    (ConvTowerConfig(width=128, channels=(32, 64, 128), image_size=64, stem=16, blocks=1),)
)
_CONV4 = VisionConfig(
    (ConvTowerConfig(width=128, channels=(32, 64, 128, 128), image_size=64, stem=16, blocks=1),)
)
# The same net behind a stride-2 stem on 128 px renders: 4x the pixels, the same 4x4 cells.
_CONV4_128 = VisionConfig((dataclasses.replace(_CONV4.towers[0], image_size=128, stem_stride=2),))
# The three-stage net behind a stride-2 stem at 64 px: the same 4x4 cells for 0.56x the step
# (the `mini` tower since session 24).
_CONV3_S2 = VisionConfig((dataclasses.replace(_CONV.towers[0], stem_stride=2),))
# The same net with 32 spatial-softmax keypoints of its 16x16 stage-1 map added to every cell.
_CONV4_KP = VisionConfig((dataclasses.replace(_CONV4.towers[0], keypoints=32, keypoint_stage=1),))


@dataclasses.dataclass(frozen=True)
class Variant:
    model: ModelConfig
    description: str
    train_args: tuple[str, ...] = ()  # extra train.py arguments
    steps_of: str | None = None  # train as many steps as this variant (equal compute)


def _compact(vision) -> ModelConfig:
    return dataclasses.replace(_VIT, vision=vision, action_tokens_per_step=1, lang_group=8)


OFT_BASELINE = ("--no-p2p", "--no-mc", "--no-dpp", "--no-sdg")
VARIANTS = {
    "vit": Variant(_VIT, "ViT patch 8 (64 tokens/view), OFT's T*F action tokens, 48 byte tokens"),
    "conv": Variant(
        dataclasses.replace(_VIT, vision=_CONV),
        "ConvNet 8x8 cells (64 tokens/view), OFT's T*F action tokens, 48 byte tokens",
    ),
    "conv_compact": Variant(
        _compact(_CONV),
        "ConvNet 8x8 cells, 1 action token per chunk step, 8 bytes per language token",
    ),
    "conv4_compact": Variant(
        _compact(_CONV4),
        "ConvNet 4x4 cells (16 tokens/view), 1 action token per step, 8 bytes/token",
    ),
    "conv4_compact_128px": Variant(
        _compact(_CONV4_128),
        "conv4_compact on 128 px cameras behind a stride-2 stem (4x4 cells)",
    ),
    "conv3_compact_s2stem": Variant(
        _compact(_CONV3_S2),
        "stride-2 stem + three stages at 64 px: the same 4x4 cells, 0.56x the step (session 24)",
    ),
    "conv4_compact_keypoints": Variant(
        _compact(_CONV4_KP),
        "conv4_compact + 32 spatial-softmax keypoints of the 16x16 map, added to every cell",
    ),
    # The paper's claim at this budget: the same model and steps without P2P, MC, DPP, SDG.
    "conv4_compact_oft": Variant(
        _compact(_CONV4),
        "conv4_compact as the OFT baseline (no P2P, MC, DPP, SDG; same steps)",
        OFT_BASELINE,
        "conv4_compact",
    ),
    # Learning-rate and augmentation variants of the default: the same model, so the same steps.
    "conv4_compact_lr1e-3": Variant(
        _compact(_CONV4), "conv4_compact at peak lr 1e-3", ("--lr", "1e-3"), "conv4_compact"
    ),
    "conv4_compact_lr2e-3": Variant(
        _compact(_CONV4), "conv4_compact at peak lr 2e-3", ("--lr", "2e-3"), "conv4_compact"
    ),
    "conv4_compact_lr3e-4": Variant(
        _compact(_CONV4), "conv4_compact at peak lr 3e-4", ("--lr", "3e-4"), "conv4_compact"
    ),
    "conv4_compact_lr2e-4": Variant(
        _compact(_CONV4), "conv4_compact at peak lr 2e-4", ("--lr", "2e-4"), "conv4_compact"
    ),
    "conv4_compact_noaug": Variant(
        _compact(_CONV4),
        "conv4_compact without augmentation",
        ("--train.no-augment",),
        "conv4_compact",
    ),
}


def _run(cmd: list[str], log: str) -> None:
    print(" ".join(cmd), flush=True)
    with open(log, "w") as fh:
        rc = subprocess.call([sys.executable, *cmd], stdout=fh, stderr=subprocess.STDOUT, cwd=REPO)
    if rc != 0:
        raise SystemExit(f"design_search: failed (exit {rc}); see {log}")


def _read(path: str):
    with open(path) as f:
        return json.load(f)


def run_variant(name: str, args) -> dict:
    v = VARIANTS[name]
    run = os.path.join(args.out, name)
    os.makedirs(args.out, exist_ok=True)
    cfg_path = os.path.join(args.out, f"{name}.model.json")
    fileio.write_json(cfg_path, config_to_dict(v.model))
    timed = v.steps_of or name
    step_path = os.path.join(args.out, f"{timed}.step.json")
    if not os.path.isfile(step_path):
        _run(
            [
                "-m",
                "bench.bench_train_step",
                "--model-config",
                cfg_path,
                "--batch-size",
                str(args.batch_size),
                "--repeats",
                "5",
                "--json",
                step_path,
            ],
            os.path.join(args.out, f"{timed}.step.log"),
        )
    step = _read(step_path)
    steps = int(args.minutes * 60 * 1000 / step["step_ms"])
    if not os.path.isfile(os.path.join(run, "train_done.json")):
        cmd = [
            os.path.join(REPO, "train.py"),
            "--scale",
            "mini",
            "--model-config",
            cfg_path,
            "--data",
            args.data,
            "--out",
            run,
            "--steps",
            str(steps),
            "--save-every",
            str(steps),
            "--eval-episodes",
            "0",
            "--no-progress",
        ]
        cmd += list(v.train_args)
        if os.path.isfile(os.path.join(run, "config.json")):
            cmd.append("--resume")
        _run(cmd, os.path.join(args.out, f"{name}.train.log"))
        fileio.write_json(os.path.join(run, "train_done.json"), {"steps": steps})
    heldout = os.path.join(run, "eval", "heldout.json")
    if not os.path.isfile(heldout):
        _run(
            [
                "-m",
                "leevla_jax.evaluation.heldout",
                "--checkpoint",
                run,
                "--data",
                args.heldout.format(px=v.model.image_size),
                "--out",
                heldout,
            ],
            os.path.join(args.out, f"{name}.heldout.log"),
        )
    results = os.path.join(run, "eval", "results.json")
    if args.episodes and not os.path.isfile(results):
        _run(
            [
                os.path.join(REPO, "eval.py"),
                "--checkpoint",
                run,
                "--suite",
                "goal",
                "--episodes",
                str(args.episodes),
                "--seeds",
                "1",
                "--first-seed",
                str(FIRST_EVAL_SEED),
                "--videos",
                "0",
                "--out",
                os.path.join(run, "eval"),
                "--no-progress",
            ],
            os.path.join(args.out, f"{name}.eval.log"),
        )
    train_s = _train_seconds(os.path.join(args.out, f"{name}.train.log"))
    row = {
        "variant": name,
        "description": v.description,
        "train_args": list(v.train_args),
        "steps": steps,
        "steps_of": v.steps_of,
        "step_ms_bench": step["step_ms"],
        "samples_per_s_bench": step["samples_per_s"],
        "gflop_per_step": step["gflop_per_step"],
        "params": step["params"],
        "train_s": train_s,
        "heldout": _read(heldout),
    }
    if os.path.isfile(results):
        goal = _read(results)["suites"]["goal"]
        row["success"], row["episodes"] = goal["success"], goal["episodes"]
    return row


def _train_seconds(log: str):
    if not os.path.isfile(log):
        return None
    for line in open(log):
        if line.startswith("trained ") and " steps in " in line:
            return float(line.split(" steps in ")[1].split(" s")[0])
    return None


def table(rows: list[dict]) -> str:
    lines = [
        "| variant | what | ms/step (B=16) | samples/s | GFLOP/step | steps | train s | "
        "held-out L1 ± s.e. | goal success |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(rows, key=lambda r: r["heldout"]["l1"]):
        suc = f"{100 * r['success']:.0f} % ({r['episodes']} ep.)" if "success" in r else "—"
        lines.append(
            f"| {r['variant']} | {r['description']} | {r['step_ms_bench']:.0f} | "
            f"{r['samples_per_s_bench']:.1f} | {r['gflop_per_step']:.1f} | {r['steps']} | "
            f"{r['train_s'] or float('nan'):.0f} | {r['heldout']['l1']:.3f} ± "
            f"{r['heldout']['l1_se']:.3f} | {suc} |"
        )
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", default="runs/design")
    p.add_argument("--data", default="data")
    p.add_argument(
        "--heldout",
        required=True,
        help="held-out demos of the goal suite (a folder); '{px}' in it becomes the variant's "
        "image size, e.g. HELDOUT/{px}px/goal when variants differ in resolution",
    )
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--minutes", type=float, default=8.0, help="training wall-clock per variant")
    p.add_argument("--batch-size", type=int, default=16)
    p.add_argument(
        "--episodes", type=int, default=10, help="per task, evaluation seed 100 (0 = none)"
    )
    p.add_argument("--table", action="store_true", help="only print the table of finished variants")
    args = p.parse_args(argv)
    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown:
        p.error(f"unknown variants {unknown}; have {list(VARIANTS)}")
    summary_path = os.path.join(args.out, "design.json")
    summary = _read(summary_path) if os.path.isfile(summary_path) else {}
    if not args.table:
        for name in names:
            summary[name] = run_variant(name, args)
            fileio.write_json(summary_path, summary)
    print(table(list(summary.values())))
    return 0


if __name__ == "__main__":
    sys.exit(main())
