"""Training from pretrained weights: what `train.py --backbone DIR --vision DIR[,DIR]
[--lora-rank R]` calls (SPEC §3, §6).

- The model config comes from the directories (assemble.pretrained_config); the instruction
  tokenizer is the backbone's `tokenizer.json`.
- Pretrained E_v -> the target encoder is FROZEN (SPEC §3): `ema_decay = 1.0`, so the target
  stays the loaded towers while the online encoder is fine-tuned.
- `lora_rank > 0`: LoRA adapters on every attention / MLP projection of the backbone; the
  backbone's own weights and the token table are frozen (stop-gradient, and their updates are
  zeroed, so AdamW's decoupled weight decay cannot move them either); the adapters, the vision
  towers, projector, proprio, action head and decoder train. (OpenVLA-OFT applies LoRA to
  every linear layer, vision included; here it is the backbone, as the issue asks.)
- `training.train` creates its state itself; the loaded state reaches it as the step-0
  checkpoint of the run (`prepare`), which `train(resume=True)` restores. So the run folder
  also records the exact starting weights, and `--resume` works unchanged.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
import optax

from leevla_jax.config import ModelConfig, TrainConfig
from leevla_jax.model.lora import lora_trainable_mask
from leevla_jax.model.pretrained.assemble import Checkpoints, load_params, pretrained_config
from leevla_jax.model.pretrained.report import LoadReport
from leevla_jax.model.pretrained.tokenizer import HFTokenizer

LOAD_REPORT = "pretrained_load.json"


def make_finetune_step(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    trainable=None,
    *,
    jit: bool = True,
    compiler_options: dict | None = None,
):
    """train_step(state, batch, key) -> (state, metrics) like training.make_train_step, with the
    leaves where `trainable` (a bool pytree like params) is False frozen. trainable=None: the
    plain training step."""
    from leevla_jax.training.state import TrainState, ema_update, lr_schedule, make_optimizer
    from leevla_jax.training.step import make_loss_fn, make_train_step

    if trainable is None:
        return make_train_step(model_cfg, train_cfg, jit=jit, compiler_options=compiler_options)
    loss_fn = make_loss_fn(model_cfg, train_cfg)
    tx = make_optimizer(train_cfg)
    schedule = lr_schedule(train_cfg)
    keep = lambda tree: jax.tree_util.tree_map(
        lambda x, t: x if t else jnp.zeros_like(x), tree, trainable
    )

    def frozen_loss(params, *args):
        # stop_gradient: XLA drops the weight-gradient matmuls of the frozen leaves.
        params = jax.tree_util.tree_map(
            lambda p, t: p if t else jax.lax.stop_gradient(p), params, trainable
        )
        return loss_fn(params, *args)

    def train_step(state, batch, key):
        (_, metrics), grads = jax.value_and_grad(frozen_loss, has_aux=True)(
            state.params, state.target_params, batch, key
        )
        grads = keep(grads)
        updates, opt_state = tx.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, keep(updates))
        target = ema_update(state.target_params, params["vision"], train_cfg.ema_decay)
        metrics = dict(metrics, grad_norm=optax.tree.norm(grads), lr=schedule(state.step))
        return TrainState(
            step=state.step + 1, params=params, target_params=target, opt_state=opt_state
        ), metrics

    return jax.jit(train_step, compiler_options=compiler_options) if jit else train_step


def initial_state(
    model_cfg: ModelConfig, train_cfg: TrainConfig, ckpts: Checkpoints, key, num_tokens: int = 8
):
    """A fresh TrainState with the pretrained parts loaded and the target encoder = the loaded
    towers. -> (state, LoadReport)."""
    from leevla_jax.training.state import TrainState, create_train_state

    state = create_train_state(model_cfg, train_cfg, key, num_tokens)
    params, report = load_params(model_cfg, ckpts, key, params=state.params)
    target = jax.tree_util.tree_map(jnp.copy, params["vision"])
    # AdamW's state is zeros of the parameter shapes: independent of the values, reused.
    return TrainState(
        step=state.step, params=params, target_params=target, opt_state=state.opt_state
    ), report


class PretrainedRun:
    """train.py's pretrained setup. Reads only configs on construction (errors before any data
    collection); weights are read in `prepare`."""

    def __init__(
        self,
        model_cfg: ModelConfig,
        train_cfg: TrainConfig,
        backbone: str | None = None,
        vision: Sequence[str] = (),
        lora_rank: int = 0,
        feature_layer: int = -2,
    ):
        if lora_rank < 0:
            raise ValueError(f"--lora-rank must be >= 0, got {lora_rank}")
        self.model_cfg, self.ckpts = pretrained_config(
            model_cfg, backbone, vision, lora_rank=lora_rank, feature_layer=feature_layer
        )
        self.train_cfg = dataclasses.replace(train_cfg, ema_decay=1.0) if vision else train_cfg
        self.tokenizer = (
            HFTokenizer(backbone, vocab_limit=self.model_cfg.backbone.vocab) if backbone else None
        )
        self.lora_rank = lora_rank
        self.report: LoadReport | None = None

    def describe(self) -> str:
        b, v = self.model_cfg.backbone, self.model_cfg.vision
        bb = self.ckpts.backbone.directory if self.ckpts.backbone else "random init"
        lines = [
            f"pretrained: backbone {bb} ({b.hidden} wide, {b.layers} layers), vision "
            f"{[c.directory for c in self.ckpts.vision] or 'random init'} (d0 = {v.d0}), "
            f"LoRA rank {self.lora_rank or 'off'}, target encoder "
            f"{'frozen' if self.train_cfg.ema_decay == 1.0 else 'EMA'}"
        ]
        return "\n".join(lines + [f"  note: {n}" for n in self.ckpts.notes])

    def trainable(self, params):
        return lora_trainable_mask(params) if self.lora_rank else None

    def tokenize_dataset(self, dataset) -> None:
        """Re-tokenize a LiberoDataset's instructions with the backbone's tokenizer (it holds
        byte-level tokens per task file: `task_tokens`, `task_token_mask`, `max_tokens`)."""
        if self.tokenizer is None:
            return
        texts = list(dataset.instructions)
        m = self.tokenizer.max_len(texts)
        enc = [self.tokenizer.encode(t, m) for t in texts]
        dataset.task_tokens = np.stack([e[0] for e in enc])
        dataset.task_token_mask = np.stack([e[1] for e in enc])
        dataset.max_tokens = m

    def prepare(
        self,
        checkpoint_dir: str,
        *,
        resume: bool,
        num_tokens: int,
        mesh=None,
        report_path: str | None = None,
        compiler_options: dict | None = None,
        seed: int | None = None,
    ) -> dict:
        """Unless an existing run is resumed: load the weights and save them as the step-0
        checkpoint in `checkpoint_dir`. -> keyword arguments for `training.train` (resume=True
        and, with LoRA, the frozen-leaf train step)."""
        from leevla_jax.training import sharding as shd
        from leevla_jax.training.checkpoint import Checkpointer
        from leevla_jax.training.state import abstract_train_state

        ckpt = Checkpointer(checkpoint_dir, keep=self.train_cfg.keep_checkpoints)
        try:
            if not (resume and ckpt.latest_step() is not None):
                if ckpt.latest_step() is not None:
                    raise FileExistsError(
                        f"{checkpoint_dir} already holds checkpoints; pass "
                        "resume=True to continue that run"
                    )
                key = jax.random.key(self.train_cfg.seed if seed is None else seed)
                state, self.report = initial_state(
                    self.model_cfg, self.train_cfg, self.ckpts, key, num_tokens
                )
                print(self.report.summary(), flush=True)
                if report_path:
                    self.report.save(report_path)
                ckpt.save(state, {"pretrained": self.report.summary()})
                del state
        finally:
            ckpt.close()
        kwargs: dict = {"resume": True}
        if self.lora_rank:
            abstract = abstract_train_state(self.model_cfg, self.train_cfg, num_tokens).params
            step = make_finetune_step(
                self.model_cfg,
                self.train_cfg,
                self.trainable(abstract),
                jit=mesh is None,
                compiler_options=compiler_options,
            )
            kwargs["train_step"] = (
                shd.shard_train_step(step, mesh, compiler_options) if mesh is not None else step
            )
        return kwargs
