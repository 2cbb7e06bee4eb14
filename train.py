"""Train LEEVLA end to end: `python train.py --scale mini`.

On a fresh machine this one command collects the demonstrations it needs (cached under --data),
computes normalization statistics, trains with a progress bar, writes the run folder
(training/run_dir.py: config, stats, metrics, TensorBoard, orbax checkpoints) and finishes with
a short batched closed-loop evaluation whose success table it prints.

Collection and the final evaluation step MJX physics, which needs an XLA CPU flag that slows
dense training (envs/xla.py, SPEC §9): they run as subprocesses (`python -m envs.collect`,
`eval.py`) with the flag, and this process trains without it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

# Demonstrations and the final evaluation per scale: (demos per task, eval episodes per task).
COLLECT_BATCH = 64
DATA_DEFAULTS = {"tiny": (2, 1), "mini": (50, 10), "mini-paper": (50, 10), "large-paper": (50, 10)}
HERE = os.path.dirname(os.path.abspath(__file__))


def parse_args(argv=None):
    from leevla_jax.config import ABLATION_FLAGS, SCALES
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scale", default="mini", choices=sorted(SCALES))
    p.add_argument("--suite", default="goal", help="suite to train on (or 'all')")
    p.add_argument("--tasks", default=None, help="comma-separated subset of the suite's tasks")
    p.add_argument("--data", default="data", help="demonstration cache (LIBERO-layout HDF5)")
    p.add_argument("--out", default=None, help="run folder (default runs/<scale>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--lr", type=float, default=None, help="peak learning rate")
    p.add_argument("--model-config", default=None,
                   help="JSON file of a ModelConfig (e.g. the 'model' entry of a run's "
                        "config.json) replacing the scale's model (design searches)")
    p.add_argument("--save-every", type=int, default=None)
    p.add_argument("--demos", type=int, default=None, help="demonstrations per task to collect")
    p.add_argument("--eval-episodes", type=int, default=None, help="0 skips the final evaluation")
    for name in ABLATION_FLAGS:
        p.add_argument(f"--no-{name}", action="store_true", help=f"ablation: switch {name} off")
    p.add_argument("--coordinator", default=None, help="multi-host: coordinator HOST:PORT")
    p.add_argument("--num-processes", type=int, default=1)
    p.add_argument("--process-id", type=int, default=0)
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--backbone", default=None,
                   help="Hugging Face folder of a Qwen2/Llama model (config.json, *.safetensors, "
                        "tokenizer.json) to start the backbone from (docs/PRETRAINED.md)")
    p.add_argument("--vision", default=None,
                   help="comma-separated HF folders of DINOv2/SigLIP towers, fused channel-wise")
    p.add_argument("--lora-rank", type=int, default=0,
                   help="LoRA rank on the backbone's projections (0 = off; OpenVLA-OFT used 32)")
    return p.parse_args(argv)


def init_distributed(args) -> None:
    if args.num_processes > 1:
        import jax
        if args.coordinator is None:
            raise SystemExit("--num-processes > 1 needs --coordinator HOST:PORT")
        if jax.devices()[0].platform == "cpu":
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(args.coordinator, num_processes=args.num_processes,
                                   process_id=args.process_id)


def build_configs(args):
    from leevla_jax.config import ABLATION_FLAGS, TRAIN_DEFAULTS, get_scale, with_ablations
    from leevla_jax.config import model_config_from_file
    model_cfg = get_scale(args.scale)
    if args.model_config:
        try:
            model_cfg = model_config_from_file(args.model_config)
        except (OSError, ValueError) as e:
            raise SystemExit(f"train.py: --model-config {args.model_config}: {e}")
    train_cfg = TRAIN_DEFAULTS[args.scale]
    overrides = {k: v for k, v in (("steps", args.steps), ("batch_size", args.batch_size),
                                   ("seed", args.seed), ("save_every", args.save_every),
                                   ("lr", args.lr)) if v is not None}
    train_cfg = dataclasses.replace(train_cfg, **overrides)
    train_cfg = with_ablations(train_cfg, [n for n in ABLATION_FLAGS if getattr(args, f"no_{n}")])
    return model_cfg, train_cfg


def run_mjx_subprocess(cmd: list[str]) -> int:
    """Run a physics phase (collection, evaluation) in its own process, with the MJX flag."""
    from envs.xla import with_mjx_flag
    return subprocess.run([sys.executable, *cmd], env=with_mjx_flag(os.environ), cwd=HERE).returncode


def collect_data(args, image_size: int, demos: int):
    """`python -m envs.collect` into DATA/<size>px/<suite>/ (complete task files are reused);
    -> the suite folder, or the task files with --tasks."""
    folder = os.path.abspath(os.path.join(args.data, f"{image_size}px"))
    tasks = args.tasks.split(",") if args.tasks else None
    with tempfile.TemporaryDirectory() as tmp:
        summary_path = os.path.join(tmp, "summary.json")
        # 64 envs per vmapped call: a 128-env collection hung here in JAX's batched LAPACK
        # kernels (the SPEC §9 deadlock), 64 has not.
        cmd = ["-m", "envs.collect", "--suite", args.suite, "--episodes", str(demos), "--out",
               folder, "--seed", "0", "--image-size", str(image_size), "--batch",
               str(COLLECT_BATCH), "--summary-json", summary_path] + (["--tasks", *tasks] if tasks else [])
        rc = run_mjx_subprocess(cmd)
        if not os.path.isfile(summary_path):
            raise SystemExit(f"train.py: collection failed (exit code {rc}); see its output above")
        with open(summary_path) as f:
            summary = json.load(f)
    if summary["incomplete"]:
        raise SystemExit(f"train.py: collection fell short of {demos} successful demos for "
                         f"{summary['incomplete']}; not training on a partial suite")
    if tasks:
        return [t["path"] for t in summary["tasks"]]
    return os.path.join(folder, args.suite) if args.suite != "all" else folder


def make_batches(dataset, batch_size: int, seed: int, process_index: int, process_count: int):
    """step -> batch: a seeded draw of frames per step, so a resumed run sees the same batches.
    Each process takes its slice of the global batch (multi-host data parallelism)."""
    import numpy as np
    local = batch_size // process_count

    def batch(step: int):
        rng = np.random.default_rng([seed, step])
        frames = rng.choice(dataset.num_frames, size=batch_size, replace=dataset.num_frames < batch_size)
        return dataset.get_batch(np.sort(frames[process_index * local:(process_index + 1) * local]))

    return batch


def main(argv=None) -> int:
    args = parse_args(argv)
    init_distributed(args)
    import jax
    from tqdm.auto import tqdm

    from leevla_jax.data import LiberoDataset, LoaderConfig
    from leevla_jax.training import run_dir
    from leevla_jax.training.loop import NonFiniteLossError, train
    from leevla_jax.training.sharding import make_mesh

    model_cfg, train_cfg = build_configs(args)
    pre = None
    if args.backbone or args.vision or args.lora_rank:
        from leevla_jax.model.pretrained import PretrainedRun
        try:
            pre = PretrainedRun(model_cfg, train_cfg, backbone=args.backbone,
                                lora_rank=args.lora_rank,
                                vision=args.vision.split(",") if args.vision else ())
        except (OSError, ValueError) as e:  # PretrainedLoadError lists every problem
            print(f"train.py: {e}", file=sys.stderr)
            return 2
        model_cfg, train_cfg = pre.model_cfg, pre.train_cfg
        print(pre.describe(), flush=True)
    demos, eval_episodes = DATA_DEFAULTS[args.scale]
    demos = args.demos or demos
    eval_episodes = eval_episodes if args.eval_episodes is None else args.eval_episodes
    out = args.out or os.path.join("runs", f"{args.scale}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        run_dir.prepare(out, resume=args.resume)
    except run_dir.RunDirError as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 2
    phases = {}
    t0 = time.perf_counter()
    data_dir = collect_data(args, model_cfg.image_size, demos)
    phases["collect_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    stats_path = os.path.join(out, run_dir.NORM_STATS)
    from leevla_jax.data import NormStats
    stats = NormStats.load(stats_path) if args.resume and os.path.isfile(stats_path) else None
    dataset = LiberoDataset(data_dir, LoaderConfig(batch_size=train_cfg.batch_size,
                                                   chunk=model_cfg.chunk,
                                                   image_size=model_cfg.image_size, prefetch=0),
                            stats=stats)
    if pre is not None:
        pre.tokenize_dataset(dataset)  # the backbone's tokenizer.json instead of bytes
    if jax.process_index() == 0:
        dataset.stats.save(stats_path)
        if pre is not None and pre.tokenizer is not None:  # evaluation tokenizes with it too
            from leevla_jax import fileio
            with open(pre.tokenizer.file, "rb") as f:
                fileio.write_bytes(os.path.join(out, run_dir.TOKENIZER), f.read())
        run_dir.save_config(out, args.scale, model_cfg, train_cfg,
                            {"dir": data_dir, "suite": args.suite, "demos_per_task": demos,
                             "frames": dataset.num_frames, "max_tokens": dataset.max_tokens})
    phases["dataset_s"] = time.perf_counter() - t0
    print(f"dataset: {dataset.num_frames} frames from {len(dataset.files)} tasks ({dataset.mode})",
          flush=True)

    mesh = make_mesh() if jax.device_count() > 1 else None
    train_kwargs = {"resume": args.resume}
    if pre is not None:  # loaded weights -> the run's step-0 checkpoint (model/pretrained)
        train_kwargs = pre.prepare(os.path.join(out, run_dir.CHECKPOINTS), resume=args.resume,
                                   num_tokens=dataset.max_tokens, mesh=mesh,
                                   report_path=os.path.join(out, "pretrained_load.json"))
    log = run_dir.MetricsLog(out) if jax.process_index() == 0 else None
    bar = tqdm(total=train_cfg.steps, desc=f"train {args.scale}", unit="step",
               disable=args.no_progress or jax.process_index() != 0)
    t_train = time.perf_counter()

    def on_metrics(step, metrics):
        if bar.n == 0 and step > 0:
            bar.update(step)  # resumed run
        bar.update(1)
        bar.set_postfix(loss=f"{metrics['loss']:.4f}", action=f"{metrics['action']:.4f}")
        if log is not None and (step % train_cfg.log_every == 0 or step + 1 == train_cfg.steps):
            log.log(step, metrics)

    try:
        state, metrics = train(
            model_cfg, train_cfg,
            make_batches(dataset, train_cfg.batch_size, train_cfg.seed, jax.process_index(),
                         jax.process_count()),
            checkpoint_dir=os.path.join(out, run_dir.CHECKPOINTS), **train_kwargs,
            num_tokens=dataset.max_tokens, mesh=mesh, on_metrics=on_metrics)
    except NonFiniteLossError as e:
        print(f"train.py: {e}", file=sys.stderr)
        return 3
    finally:
        bar.close()
        if log is not None:
            log.close()
    phases["train_s"] = time.perf_counter() - t_train
    print(f"trained {int(state.step)} steps in {phases['train_s']:.0f} s; final loss "
          f"{metrics.get('loss', float('nan')):.4f}, action L1 {metrics.get('action', float('nan')):.4f}",
          flush=True)

    if eval_episodes > 0 and jax.process_index() == 0:
        t0 = time.perf_counter()
        eval_dir = os.path.join(out, "eval")
        suite = ["--suite", args.suite] + (["--tasks", *args.tasks.split(",")] if args.tasks else [])
        rc = run_mjx_subprocess([os.path.join(HERE, "eval.py"), "--checkpoint", out, *suite,
                                 "--episodes", str(eval_episodes), "--seeds", "1", "--videos", "1",
                                 "--out", eval_dir] + (["--no-progress"] if args.no_progress else []))
        if rc != 0:
            print(f"train.py: the final evaluation failed (exit code {rc}); the trained run is in "
                  f"{out}", file=sys.stderr)
            return rc
        phases["eval_s"] = time.perf_counter() - t0
    print("phases: " + ", ".join(f"{k} {v:.0f}" for k, v in phases.items()), flush=True)
    print(f"run folder: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
