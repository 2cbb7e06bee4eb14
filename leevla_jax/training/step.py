"""The training step (SPEC §6, paper Eq. total_loss): one pure function
`train_step(state, batch, key) -> (state, metrics)`.

    images t, t+T ─ augment (same params for t and t+T of a view)
    online  E_v(t) ─ P ─ backbone ─ action head ─ L_action (masked L1, vmapped)
    target  E_v^EMA(t), E_v^EMA(t+T) = v_t, v_tT  (stop-gradient)
    structure = losses.p2p_structure(v_tT)        (k-means + P2P order `perm`)
    pred = D(action hidden, vision hidden gathered by perm) scattered back to raster
    x_t, x_tT = P(v_t), P(v_tT); lang = embed(tokens)  (stop-gradient inside the losses)
    L_P2P, L_MC, β = losses.auxiliary_losses(...)
    total = λ1 L_action + λ2 L_P2P + λ3 L_MC ; AdamW ; EMA update of the target encoder
    (and of the policy's EMA copy when TrainConfig.policy_ema > 0).

When P2P and MC are both off the decoder, the target encoder and k-means are not run at all;
with TrainConfig.aux_batch = n > 0 they run on the batch's first n samples only.
A switched-off term is absent from the metrics.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from leevla_jax import losses
from leevla_jax.config import ModelConfig, TrainConfig
from leevla_jax.data.loader import BATCH_KEYS  # the batch the loader builds (interface C)
from leevla_jax.model import LEEVLA
from leevla_jax.training.augment import augment_batch
from leevla_jax.training.state import TrainState, ema_update, lr_schedule, make_optimizer


def check_batch(batch, model_cfg: ModelConfig):
    """Shape/key validation at trace time (interface (C)); raises naming the key."""
    missing = [k for k in BATCH_KEYS if k not in batch]
    if missing:
        raise KeyError(f"batch is missing keys {missing} (has {sorted(batch)})")
    b = batch["actions"].shape[0]
    s = model_cfg.image_size
    want = {k: (b, s, s, 3) for k in BATCH_KEYS[:4]}
    want.update(
        proprio=(b, model_cfg.proprio_dim),
        actions=(b, model_cfg.chunk, model_cfg.action_dim),
        action_mask=(b, model_cfg.chunk),
    )
    for k, shape in want.items():
        if tuple(batch[k].shape) != shape:
            raise ValueError(f"batch[{k!r}] has shape {tuple(batch[k].shape)}, expected {shape}")
    if (
        batch["tokens"].ndim != 2
        or batch["tokens"].shape != batch["token_mask"].shape
        or batch["tokens"].shape[0] != b
    ):
        raise ValueError(
            f"batch['tokens'] {batch['tokens'].shape} and batch['token_mask'] "
            f"{batch['token_mask'].shape} must both be [{b}, M]"
        )


def make_loss_fn(model_cfg: ModelConfig, train_cfg: TrainConfig, *, with_internals=False):
    """loss_fn(params, target_params, batch, key, weights=None) -> (total, metrics) of scalars.

    weights: optional {"action", "p2p", "mc"} overriding λ1..λ3 with (traced) values, so one
    compiled function can evaluate several weightings (tests). with_internals=True returns
    (total, (metrics, internals)) with the intermediate arrays (pred, v_t, v_tT, structure,
    θ/ω/β, actions) for inspection.
    """
    model = LEEVLA(model_cfg)
    aux_cfg = train_cfg.aux_loss_config()
    sg = jax.lax.stop_gradient

    def apply(params, *args, method):
        return model.apply({"params": params}, *args, method=method)

    def loss_fn(params, target_params, batch, key, weights=None):
        lam = {
            "action": train_cfg.lambda_action,
            "p2p": train_cfg.lambda_p2p,
            "mc": train_cfg.lambda_mc,
        }
        lam.update(weights or {})
        check_batch(batch, model_cfg)
        k_aug, k_km = jax.random.split(key)
        img = augment_batch(batch, k_aug, train_cfg)
        b = batch["actions"].shape[0]

        f_t = apply(params, img["agentview_rgb"], img["eye_in_hand_rgb"], method=LEEVLA.encode)
        out = apply(
            params,
            f_t,
            batch["proprio"],
            batch["tokens"],
            batch["token_mask"],
            method=LEEVLA.forward,
        )
        l_action = jnp.mean(
            jax.vmap(losses.action_l1)(
                out["actions"],
                batch["actions"].astype(jnp.float32),
                batch["action_mask"].astype(bool),
            )
        )
        total = lam["action"] * l_action
        metrics = {"action": l_action}
        internals = {"actions": out["actions"]}

        if train_cfg.use_decoder:
            # The auxiliary path sees the first n samples (TrainConfig.aux_batch; all by default).
            n = train_cfg.aux_batch or b
            if n > b:
                raise ValueError(f"TrainConfig.aux_batch {n} exceeds the batch's {b} samples")
            # Target features of frames t and t+T in one pass of the EMA encoder.
            v = sg(
                apply(
                    {"vision": target_params},
                    jnp.concatenate([img["agentview_rgb"][:n], img["future_agentview_rgb"][:n]]),
                    jnp.concatenate(
                        [img["eye_in_hand_rgb"][:n], img["future_eye_in_hand_rgb"][:n]]
                    ),
                    method=LEEVLA.encode,
                )
            )
            v_t, v_tT = v[:n], v[n:]
            structure = losses.p2p_structure(v_tT, k_km, aux_cfg)
            pred = apply(
                params,
                out["action_hidden"][:n],
                out["vision_hidden"][:n],
                structure["perm"],
                method=LEEVLA.predict_future,
            )
            x = sg(apply(params, v, method=LEEVLA.project))
            lang = sg(apply(params, batch["tokens"][:n], method=LEEVLA.embed_tokens))
            aux = losses.auxiliary_losses(
                pred,
                v_t,
                v_tT,
                x[:n],
                x[n:],
                lang,
                batch["token_mask"][:n].astype(bool),
                aux_cfg,
                structure=structure,
            )
            if train_cfg.aux.use_p2p:
                total = total + lam["p2p"] * aux["p2p"]
                metrics["p2p"] = aux["p2p"]
            if train_cfg.aux.use_mc:
                total = total + lam["mc"] * aux["mc"]
                metrics["mc"] = aux["mc"]
            internals.update(
                pred=pred,
                v_t=v_t,
                v_tT=v_tT,
                **structure,
                **{k: aux[k] for k in ("theta", "omega", "beta")},
            )
            metrics["beta_mean"] = jnp.mean(aux["beta"])
            metrics["theta_mean"] = jnp.mean(aux["theta"])
        metrics["loss"] = total
        return (total, (metrics, internals)) if with_internals else (total, metrics)

    return loss_fn


def make_train_step(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    *,
    trainable=None,
    jit: bool = True,
    compiler_options: dict | None = None,
):
    """-> train_step(state, batch, key) -> (state, metrics). Pure; jitted unless jit=False
    (the sharded variant jits it with shardings, see training.sharding). compiler_options go
    to jax.jit (tests use {"xla_backend_optimization_level": 0} to compile faster).

    trainable: params -> bool pytree (False = frozen, e.g. the backbone under LoRA): frozen
    leaves get no update (`make_optimizer`) and are stop-gradient in the loss, so XLA drops
    their weight-gradient matmuls."""
    loss_fn = make_loss_fn(model_cfg, train_cfg)
    if trainable is not None:
        unfrozen_loss = loss_fn

        def loss_fn(params, *args):
            params = jax.tree_util.tree_map(
                lambda p, t: p if t else jax.lax.stop_gradient(p), params, trainable(params)
            )
            return unfrozen_loss(params, *args)

    tx = make_optimizer(train_cfg, trainable)
    schedule = lr_schedule(train_cfg)

    def train_step(state: TrainState, batch, key):
        grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
        (_, metrics), grads = grad_fn(state.params, state.target_params, batch, key)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        target = ema_update(state.target_params, params["vision"], train_cfg.ema_decay)
        metrics = dict(metrics, grad_norm=optax.tree.norm(grads), lr=schedule(state.step))
        ema = state.ema_params
        if train_cfg.policy_ema:
            ema = ema_update(ema, params, train_cfg.policy_ema)
        new = TrainState(
            step=state.step + 1,
            params=params,
            target_params=target,
            opt_state=opt_state,
            ema_params=ema,
        )
        return new, metrics

    return jax.jit(train_step, compiler_options=compiler_options) if jit else train_step
