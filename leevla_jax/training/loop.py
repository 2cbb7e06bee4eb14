"""The training loop that train.py drives (SPEC §6): state creation or resume, the jitted (or
data-parallel) train step, NaN/inf detection, periodic orbax checkpoints.

Determinism: parameters come from `seed`, the step key of step s is fold_in(key(seed), s) (so a
resumed run draws the same keys as an uninterrupted one) and XLA on CPU is deterministic, so
the same seed and batches give the same losses.
"""

from __future__ import annotations

import math
import os
from typing import Callable, Iterable, Iterator

import jax
import numpy as np

from leevla_jax.config import ModelConfig, TrainConfig
from leevla_jax.training import sharding as shd
from leevla_jax.training.checkpoint import Checkpointer
from leevla_jax.training.state import abstract_train_state, create_train_state
from leevla_jax.training.step import make_train_step

# Checked in this order, so the message names the loss term that went bad first.
CHECKED_TERMS = ("action", "p2p", "mc", "loss", "grad_norm")


class NonFiniteLossError(FloatingPointError):
    def __init__(self, step: int, term: str, value: float, last_checkpoint: int | None):
        self.step, self.term, self.value, self.last_checkpoint = step, term, value, last_checkpoint
        where = (
            "no checkpoint was written yet"
            if last_checkpoint is None
            else f"the last good checkpoint is step {last_checkpoint}"
        )
        super().__init__(f"non-finite {term} = {value} at step {step}; training stopped, {where}")


def check_finite(metrics: dict, step: int, last_checkpoint: int | None = None):
    for term in CHECKED_TERMS:
        if term in metrics and not math.isfinite(float(metrics[term])):
            raise NonFiniteLossError(step, term, float(metrics[term]), last_checkpoint)


def step_key(seed: int, step: int):
    return jax.random.fold_in(jax.random.fold_in(jax.random.key(seed), 1), step)


def train(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    batches: Iterable[dict] | Callable[[int], dict],
    *,
    checkpoint_dir: str | None = None,
    resume: bool = False,
    num_steps: int | None = None,
    num_tokens: int = 8,
    mesh=None,
    train_step=None,
    trainable=None,
    on_metrics: Callable[[int, dict], None] | None = None,
    should_stop: Callable[[int], bool] | None = None,
    compiler_options: dict | None = None,
):
    """Train until state.step == num_steps (default train_cfg.steps).

    batches: an iterator of batch dicts (interface (C)) or a function step -> batch (preferred:
      a resumed run then sees the same batches as an uninterrupted one).
    checkpoint_dir: orbax checkpoints every train_cfg.save_every steps and at the end (keeping
      train_cfg.keep_checkpoints). A folder that already holds checkpoints is refused unless
      resume=True, which continues from the latest complete one.
    mesh: a jax.sharding.Mesh: 1-D ("data",) for data parallelism (batch split, state
      replicated), or 2-D ("data", "fsdp") from sharding.make_fsdp_mesh for FSDP (large
      parameters and their optimizer state split over "fsdp", batch over both axes).
    train_step: a prebuilt step (e.g. shared between tests); default make_train_step(...).
    trainable: params -> bool pytree, False for frozen leaves (LoRA: model.lora.lora_trainable_mask);
      the state, its checkpoints and the step follow `state.make_optimizer(train_cfg, trainable)`.
    on_metrics(step, metrics): called after each step with host floats (step = index of the
      step just taken, 0-based).
    should_stop(steps_taken): asked after each step; True ends training there, before num_steps,
      with the state saved (a time budget's deadline, train.py).
    Returns (state, last_metrics). Raises NonFiniteLossError on a NaN/inf loss (the state of
    that step is not saved).
    """
    total = train_cfg.steps if num_steps is None else num_steps
    ckpt = None
    state = None
    if checkpoint_dir is not None:
        exists = os.path.isdir(checkpoint_dir) and bool(os.listdir(checkpoint_dir))
        ckpt = Checkpointer(checkpoint_dir, keep=train_cfg.keep_checkpoints)
        if exists and not resume and ckpt.latest_step() is not None:
            raise FileExistsError(
                f"{checkpoint_dir} already holds checkpoints (latest step "
                f"{ckpt.latest_step()}); pass resume=True to continue"
            )
        if resume and ckpt.latest_step() is not None:
            abstract = abstract_train_state(model_cfg, train_cfg, num_tokens, trainable)
            if mesh is None:
                shardings = None
            elif shd.FSDP_AXIS in mesh.axis_names:
                shardings = shd.fsdp_shardings(abstract, mesh)
            else:
                shardings = shd.replicated(mesh)
            state, _ = ckpt.restore(abstract, shardings=shardings)
            if mesh is None:
                # orbax returns arrays committed to one device, a fresh state's are uncommitted:
                # the two lower to different programs, so the resumed run would compile its
                # step again instead of reusing the persistent compilation cache's.
                state = jax.device_put(jax.device_get(state))
    if state is None:
        key = jax.random.key(train_cfg.seed)
        state = create_train_state(model_cfg, train_cfg, key, num_tokens, trainable)
    fsdp = mesh is not None and shd.FSDP_AXIS in mesh.axis_names
    if train_step is None:
        unjitted = lambda: make_train_step(  # noqa: E731
            model_cfg, train_cfg, trainable=trainable, jit=False
        )
        if fsdp:
            train_step = shd.shard_train_step_fsdp(
                unjitted(),
                mesh,
                abstract_train_state(model_cfg, train_cfg, num_tokens, trainable),
                compiler_options=compiler_options,
            )
        elif mesh is not None:
            train_step = shd.shard_train_step(unjitted(), mesh, compiler_options)
        else:
            train_step = make_train_step(
                model_cfg, train_cfg, trainable=trainable, compiler_options=compiler_options
            )
    if fsdp:
        state = shd.shard_state_fsdp(state, mesh)
    elif mesh is not None:
        state = shd.replicate(state, mesh)

    get = batches if callable(batches) else None
    it: Iterator | None = None if get else iter(batches)
    last_saved = ckpt.latest_step() if ckpt else None
    metrics: dict = {}
    step = int(jax.device_get(state.step))
    while step < total:
        batch = get(step) if get else next(it, None)
        if batch is None:
            break
        if mesh is not None:
            shd.check_divisible(int(np.shape(batch["actions"])[0]), mesh)
            batch = shd.shard_batch_fsdp(batch, mesh) if fsdp else shd.shard_batch(batch, mesh)
        new_state, m = train_step(state, batch, step_key(train_cfg.seed, step))
        metrics = {k: float(v) for k, v in jax.device_get(m).items()}
        check_finite(metrics, step, last_saved)
        state = new_state
        if on_metrics is not None:
            on_metrics(step, metrics)
        step += 1
        if ckpt and (step % train_cfg.save_every == 0 or step == total):
            last_saved = ckpt.save(state, {"metrics": metrics})
        if should_stop is not None and step < total and should_stop(step):
            break
    if ckpt:
        if last_saved != step and step > 0:
            ckpt.save(state, {"metrics": metrics})
        ckpt.close()
    return state, metrics
