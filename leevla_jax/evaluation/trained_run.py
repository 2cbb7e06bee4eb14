"""Load a trained run folder (training.run_dir layout) as a policy for evaluation."""

from __future__ import annotations

import dataclasses
import os

from leevla_jax.config import ModelConfig, TrainConfig
from leevla_jax.data.normalize import NormStats
from leevla_jax.training import run_dir


@dataclasses.dataclass
class LoadedRun:
    path: str
    scale: str
    model_cfg: ModelConfig
    train_cfg: TrainConfig
    stats: NormStats
    params: dict  # the weights evaluated: the policy EMA or the online params (`weights`)
    target_params: dict  # EMA target encoder (DGDP diagnostics)
    step: int
    data: dict  # config.json's "data" entry (where the demonstrations are)
    tokenizer_file: str | None = None  # the run's tokenizer.json (pretrained backbone) or None
    weights: str = "online"  # which parameters `params` holds: "ema" or "online"
    # config.json's eval.replan_every: how the run's policy executes its chunks unless eval.py
    # is told otherwise (None: the whole chunk, the LIBERO protocol).
    replan_every: int | None = None

    def policy(self):
        from leevla_jax.model.policy import policy_for

        return policy_for(self.model_cfg, self.train_cfg.inference_crop_area, self.tokenizer_file)

    def controller_factory(self):
        from leevla_jax.evaluation.rollout import policy_controller

        policy = self.policy()
        return lambda env: policy_controller(env, policy, self.params, self.stats)


WEIGHTS = ("auto", "ema", "online")


def load_run(path: str, step: int | None = None, weights: str = "auto") -> LoadedRun:
    """config.json + norm_stats.json + the latest (or given) complete checkpoint of a run.

    weights: "ema" the policy EMA (runs trained with --train.policy-ema), "online" the
    optimizer's parameters, "auto" the EMA where the run kept one.
    Raises run_dir.RunDirError naming the missing or incompatible piece.
    """
    if weights not in WEIGHTS:
        raise ValueError(f"weights {weights!r}: must be one of {', '.join(WEIGHTS)}")
    if not os.path.isdir(path):
        raise run_dir.RunDirError(f"--checkpoint {path}: no such run folder")
    raw, model_cfg, train_cfg = run_dir.load_config(path)
    stats_path = os.path.join(path, run_dir.NORM_STATS)
    if not os.path.isfile(stats_path):
        raise run_dir.RunDirError(f"{path}: {run_dir.NORM_STATS} is missing")
    try:
        stats = NormStats.load(stats_path)
    except ValueError as e:  # names the file and what is wrong
        raise run_dir.RunDirError(str(e)) from e
    ckpt_dir = os.path.join(path, run_dir.CHECKPOINTS)
    if not os.path.isdir(ckpt_dir):  # Checkpointer would create it in the user's folder
        raise run_dir.RunDirError(f"{path}: no complete checkpoint ({ckpt_dir} is missing)")
    from leevla_jax.training.checkpoint import Checkpointer
    from leevla_jax.training.state import abstract_train_state

    ckpt = Checkpointer(ckpt_dir)
    try:
        if ckpt.latest_step() is None:
            raise run_dir.RunDirError(f"{path}: no complete checkpoint in {ckpt_dir}")
        if step is not None and step not in ckpt.all_steps():
            raise run_dir.RunDirError(
                f"{ckpt_dir}: no checkpoint of step {step}; have {sorted(ckpt.all_steps())}"
            )
        try:
            state, _ = ckpt.restore(abstract_train_state(model_cfg, train_cfg), step)
        except (ValueError, KeyError, TypeError) as e:
            raise run_dir.RunDirError(
                f"{ckpt_dir}: the checkpoint does not match the model of config.json "
                f"(scale {raw.get('scale')!r}): {e}"
            ) from e
    finally:
        ckpt.close()
    if weights == "ema" and state.ema_params is None:
        raise run_dir.RunDirError(
            f"{path}: --weights ema, but the run kept no policy EMA (train.policy_ema is 0)"
        )
    use_ema = weights != "online" and state.ema_params is not None
    tok = os.path.join(path, run_dir.TOKENIZER)
    return LoadedRun(
        path,
        raw.get("scale", "?"),
        model_cfg,
        train_cfg,
        stats,
        state.ema_params if use_ema else state.params,
        state.target_params,
        int(state.step),
        raw.get("data", {}),
        tok if os.path.isfile(tok) else None,
        "ema" if use_ema else "online",
        (raw.get("eval") or {}).get("replan_every"),
    )
