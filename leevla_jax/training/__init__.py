"""Training (SPEC §6): train state, optimizer, augmentation, the jitted train step,
data-parallel sharding, orbax checkpoints and the loop train.py drives."""

from leevla_jax.training.checkpoint import Checkpointer
from leevla_jax.training.loop import NonFiniteLossError, check_finite, step_key, train
from leevla_jax.training.sharding import (
    batch_sharding,
    make_mesh,
    replicate,
    replicated,
    shard_batch,
    shard_train_step,
)
from leevla_jax.training.state import (
    TrainState,
    abstract_train_state,
    create_train_state,
    ema_update,
    lr_schedule,
    make_optimizer,
)
from leevla_jax.training.step import check_batch, make_loss_fn, make_train_step

__all__ = [
    "Checkpointer",
    "NonFiniteLossError",
    "TrainState",
    "abstract_train_state",
    "batch_sharding",
    "check_batch",
    "check_finite",
    "create_train_state",
    "ema_update",
    "lr_schedule",
    "make_loss_fn",
    "make_mesh",
    "make_optimizer",
    "make_train_step",
    "replicate",
    "replicated",
    "shard_batch",
    "shard_train_step",
    "step_key",
    "train",
]
