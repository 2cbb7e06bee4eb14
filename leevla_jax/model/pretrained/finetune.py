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

from leevla_jax.config import ModelConfig, TrainConfig
from leevla_jax.model.lora import lora_trainable_mask
from leevla_jax.model.pretrained.assemble import Checkpoints, load_params, pretrained_config
from leevla_jax.model.pretrained.report import LoadReport
from leevla_jax.model.pretrained.tokenizer import HFTokenizer

LOAD_REPORT = "pretrained_load.json"


def initial_state(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    ckpts: Checkpoints,
    key,
    num_tokens: int = 8,
    trainable=None,
):
    """A fresh TrainState with the pretrained parts loaded and the target encoder = the loaded
    towers; its optimizer state that of `make_optimizer(train_cfg, trainable)`.
    -> (state, LoadReport)."""
    from leevla_jax.training.state import create_train_state, initial_policy_ema

    state = create_train_state(model_cfg, train_cfg, key, num_tokens, trainable)
    params, report = load_params(model_cfg, ckpts, key, params=state.params)
    target = jax.tree_util.tree_map(jnp.copy, params["vision"])
    # AdamW's state is zeros of the parameter shapes: independent of the values, reused.
    return state.replace(
        params=params, target_params=target, ema_params=initial_policy_ema(params, train_cfg)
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

    @property
    def trainable(self):
        """params -> bool pytree of the leaves that train (LoRA: all but the backbone's own
        weights and the token table), or None: everything trains."""
        return lora_trainable_mask if self.lora_rank else None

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
        report_path: str | None = None,
        seed: int | None = None,
    ) -> dict:
        """Unless an existing run is resumed: load the weights and save them as the step-0
        checkpoint in `checkpoint_dir`. -> keyword arguments for `training.train` (resume=True
        and the frozen leaves, `trainable`)."""
        from leevla_jax.training.checkpoint import Checkpointer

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
                    self.model_cfg, self.train_cfg, self.ckpts, key, num_tokens, self.trainable
                )
                print(self.report.summary(), flush=True)
                if report_path:
                    self.report.save(report_path)
                ckpt.save(state, {"pretrained": self.report.summary()})
                del state
        finally:
            ckpt.close()
        return {"resume": True, "trainable": self.trainable}
