"""Train state and optimizer (SPEC §6): AdamW (optax) with linear warmup + cosine decay and
global-norm gradient clipping; an EMA copy of the vision encoder as the target encoder, and
optionally an EMA of all parameters for evaluation (TrainConfig.policy_ema)."""

from __future__ import annotations

import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct

from leevla_jax.config import ModelConfig, TrainConfig
from leevla_jax.model import LEEVLA, dummy_inputs
from leevla_jax.model.policy import INIT_COMPILER_OPTIONS


@struct.dataclass
class TrainState:
    step: jax.Array  # i32[]
    params: Any  # all LEEVLA parameters (see leevla_jax.model.leevla)
    target_params: Any  # EMA target encoder: same tree as params["vision"]
    opt_state: Any
    # EMA of all params (TrainConfig.policy_ema > 0) for evaluation; None when off.
    ema_params: Any = None


def lr_schedule(cfg: TrainConfig):
    """Linear warmup from 0 to cfg.lr over warmup_steps, then cosine decay to
    cfg.lr * end_lr_fraction at cfg.steps."""
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0,
        peak_value=cfg.lr,
        warmup_steps=max(cfg.warmup_steps, 1),
        decay_steps=max(cfg.steps, cfg.warmup_steps + 1),
        end_value=cfg.lr * cfg.end_lr_fraction,
    )


def _decay_mask(params):
    """Weight decay on matrices (kernels, embeddings) only; not on biases, norms, LayerScale."""
    return jax.tree_util.tree_map(lambda x: x.ndim >= 2, params)


def make_optimizer(
    cfg: TrainConfig, trainable: Callable[[Any], Any] | None = None
) -> optax.GradientTransformation:
    """Global-norm clipping, then AdamW with the warmup-cosine schedule.

    trainable: params -> bool pytree, False for frozen leaves (e.g. model.lora.lora_trainable_mask:
    the pretrained backbone under LoRA). optax.multi_transform sends the frozen leaves to
    set_to_zero: their updates are exactly zero (no weight decay either) and AdamW keeps no
    moments for them; clipping sees the trainable gradients only.
    """
    tx = optax.chain(
        optax.clip_by_global_norm(cfg.grad_clip),
        optax.adamw(
            lr_schedule(cfg), b1=cfg.b1, b2=cfg.b2, weight_decay=cfg.weight_decay, mask=_decay_mask
        ),
    )
    if trainable is None:
        return tx
    labels = lambda params: jax.tree_util.tree_map(  # noqa: E731
        lambda t: "train" if t else "frozen", trainable(params)
    )
    return optax.multi_transform({"train": tx, "frozen": optax.set_to_zero()}, labels)


def create_train_state(
    model_cfg: ModelConfig, train_cfg: TrainConfig, key, num_tokens: int = 8, trainable=None
) -> TrainState:
    """Fresh state: params from `key`, target encoder = a copy of params["vision"]; the
    optimizer state of `make_optimizer(train_cfg, trainable)`."""
    return _create_jit(model_cfg, train_cfg, num_tokens, trainable)(key)


@functools.lru_cache(maxsize=None)
def _create_jit(model_cfg: ModelConfig, train_cfg: TrainConfig, num_tokens: int, trainable):
    return jax.jit(
        _create_fn(model_cfg, train_cfg, num_tokens, trainable),
        compiler_options=INIT_COMPILER_OPTIONS,
    )


def _create_fn(model_cfg: ModelConfig, train_cfg: TrainConfig, num_tokens: int, trainable=None):
    model = LEEVLA(model_cfg)
    tx = make_optimizer(train_cfg, trainable)

    def create(key):
        params = model.init(key, *dummy_inputs(model_cfg, 1, num_tokens), method=LEEVLA.init_all)[
            "params"
        ]
        target = jax.tree_util.tree_map(jnp.copy, params["vision"])
        return TrainState(
            step=jnp.zeros((), jnp.int32),
            params=params,
            target_params=target,
            opt_state=tx.init(params),
            ema_params=initial_policy_ema(params, train_cfg),
        )

    return create


def initial_policy_ema(params, cfg: TrainConfig):
    """The policy EMA's start: a copy of `params` when cfg.policy_ema > 0, else None (off)."""
    return jax.tree_util.tree_map(jnp.copy, params) if cfg.policy_ema else None


def abstract_train_state(
    model_cfg: ModelConfig, train_cfg: TrainConfig, num_tokens: int = 8, trainable=None
) -> TrainState:
    """Shapes/dtypes of a train state (for checkpoint restore), nothing allocated."""
    fn = _create_fn(model_cfg, train_cfg, num_tokens, trainable)
    return jax.eval_shape(fn, jax.random.key(0))


def ema_update(target, online, decay: float):
    """target <- decay * target + (1 - decay) * online (decay = 1.0 keeps it frozen)."""
    return jax.tree_util.tree_map(lambda t, o: decay * t + (1.0 - decay) * o, target, online)
