"""Held-out action error: the L1 chunk loss of a trained policy on demonstrations it never saw.

    python -m leevla_jax.evaluation.heldout --checkpoint RUN --data HELDOUT_DIR [--out FILE.json]

Closed-loop success at small compute is coarse (a task is 0/5 until the policy is nearly right)
and binomially noisy; the same Eq. (l1_loss) that training minimizes, measured on fresh expert
demonstrations (`leevla_jax.data.collection.collect_suite` with another seed than the training data), moves
smoothly with policy quality and has a small standard error over thousands of frames. The
ablation study reports it beside success (docs/ABLATION.md).

Every frame t of every held-out demo is one sample: the policy sees frame t exactly as at
evaluation (inference parameters, the centre crop of an augmented run, no augmentation) and its
normalized chunk is compared with the demo's a[t:t+T], normalized with the RUN's statistics,
masked past the demo's end as in training. `l1_per_dim` splits it by action dimension (x, y,
z, rot x, rot y, rot z, gripper; the F terms of Eq. l1_loss, summing to `l1`): the rotation dims'
small corrections, stretched to [-1, 1] by the normalization, carry most of it (docs/RESULTS.md,
session 13).
"""

from __future__ import annotations

import argparse
import math
import sys

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax import fileio, losses

BATCH = 64  # one compiled shape; the last batch is padded and its padding dropped


def _frame_errors_fn(policy):
    """-> jitted (params, batch) -> f32[B, F]: each sample's L_action (Eq. l1_loss) split by
    action dimension: Eq. l1_loss of dimension f alone, so the F entries sum to L_action."""

    def per_dim_l1(pred, target, mask):  # [T, F] -> [F]
        return jax.vmap(losses.action_l1, in_axes=(1, 1, None))(
            pred[:, :, None], target[:, :, None], mask
        )

    def errors(params, batch):
        pred = policy.apply_tokens(
            params,
            batch["agentview_rgb"],
            batch["eye_in_hand_rgb"],
            batch["proprio"],
            batch["tokens"],
            batch["token_mask"],
        )
        return jax.vmap(per_dim_l1)(pred, batch["actions"], batch["action_mask"])

    return jax.jit(errors)


def heldout_errors(run, dataset, batch_size: int = BATCH) -> np.ndarray:
    """f32[num_frames, F]: the action L1 of `run` (evaluation.trained_run.LoadedRun) on every
    frame of `dataset` (a LiberoDataset built with the run's stats and chunk), by action
    dimension (the sum over F is Eq. l1_loss). The dataset's
    instruction tokens are replaced in place by the run's tokenizer's."""
    if dataset.config.chunk != run.model_cfg.chunk:
        raise ValueError(
            f"held-out dataset chunk {dataset.config.chunk} != the run's chunk "
            f"{run.model_cfg.chunk}"
        )
    if dataset.image_hw != (run.model_cfg.image_size,) * 2:
        raise ValueError(
            f"held-out images are {dataset.image_hw}, the run's model takes "
            f"{run.model_cfg.image_size}px"
        )
    policy = run.policy()
    # The run's own tokenizer (byte-level or the pretrained backbone's) for the instructions.
    dataset.task_tokens, dataset.task_token_mask = policy.token_table(dataset.instructions)
    fn = _frame_errors_fn(policy)
    keys = (
        "agentview_rgb",
        "eye_in_hand_rgb",
        "proprio",
        "actions",
        "action_mask",
        "tokens",
        "token_mask",
    )
    out = np.empty((dataset.num_frames, run.model_cfg.action_dim), np.float32)
    for start in range(0, dataset.num_frames, batch_size):
        idx = np.arange(start, min(start + batch_size, dataset.num_frames))
        padded = np.concatenate([idx, np.full(batch_size - len(idx), idx[-1])])
        batch = dataset.get_batch(padded)
        err = fn(run.params, {k: jnp.asarray(batch[k]) for k in keys})
        out[idx] = np.asarray(err)[: len(idx)]
    return out


def summarize(errors_per_dim: np.ndarray, dataset) -> dict:
    """errors_per_dim f32[frames, F] -> mean L1 over frames with its standard error, by action
    dimension, and per task (instruction)."""
    errors = errors_per_dim.sum(-1)
    file_of_frame = np.asarray(dataset.demo_file)[dataset.frame_demo]
    tasks = {}
    for fi, info in enumerate(dataset.files):
        e = errors[file_of_frame == fi]
        tasks[info.language_instruction] = {"l1": float(e.mean()), "frames": int(e.size)}
    # Frames of one demo are correlated: the standard error is taken over per-demo means.
    demo_means = np.array(
        [errors[dataset.frame_demo == d].mean() for d in range(len(dataset.demo_len))]
    )
    return {
        "l1": float(errors.mean()),
        "l1_per_dim": [float(v) for v in errors_per_dim.mean(0)],
        "l1_se": float(demo_means.std(ddof=1) / math.sqrt(len(demo_means)))
        if len(demo_means) > 1
        else 0.0,
        "frames": int(errors.size),
        "demos": int(len(demo_means)),
        "tasks": tasks,
    }


def evaluate_heldout(
    checkpoint: str, data: str, step: int | None = None, weights: str = "auto"
) -> dict:
    from leevla_jax.data import LiberoDataset, LoaderConfig
    from leevla_jax.evaluation.trained_run import load_run

    run = load_run(checkpoint, step, weights)
    dataset = LiberoDataset(
        data,
        LoaderConfig(
            chunk=run.model_cfg.chunk,
            image_size=run.model_cfg.image_size,
        ),
        stats=run.stats,
    )
    result = summarize(heldout_errors(run, dataset), dataset)
    result.update(checkpoint=checkpoint, step=run.step, weights=run.weights, data=data)
    return result


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", required=True, help="run folder (train.py --out)")
    p.add_argument("--data", required=True, help="held-out demos: a task file or a folder of them")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    p.add_argument("--out", default=None, help="write the result as JSON here")
    from leevla_jax.evaluation.trained_run import WEIGHTS

    p.add_argument(
        "--weights",
        choices=WEIGHTS,
        default="auto",
        help="the policy EMA or the online parameters (auto: the EMA where the run kept one)",
    )
    args = p.parse_args(argv)
    from leevla_jax.training.run_dir import RunDirError

    try:
        result = evaluate_heldout(args.checkpoint, args.data, args.step, args.weights)
    except (RunDirError, ValueError, OSError) as e:
        print(f"heldout: {e}", file=sys.stderr)
        return 2
    print(
        f"held-out action L1 of {args.checkpoint} (step {result['step']}, "
        f"{result['weights']} weights): {result['l1']:.4f} "
        f"± {result['l1_se']:.4f} over {result['demos']} demos ({result['frames']} frames)"
    )
    if args.out:
        fileio.write_json(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
