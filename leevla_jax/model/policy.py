"""Parameter initialization, parameter counting and the inference policy (SPEC §3).

`Policy(cfg).apply(params, obs, instruction) -> actions f32[T, F]` runs E_v, P, the backbone and
the action head only (no decoder, DGDP or SFFG). Proprio in and actions out are in the
normalized space of SPEC §5 (normalization statistics are applied by the caller: data /
evaluation own them).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax.config import ModelConfig, VisionTowerConfig
from leevla_jax.data import tokenizer
from leevla_jax.model import image_ops
from leevla_jax.model.leevla import LEEVLA
from leevla_jax.model.vision import ViTTower

TRAINING_ONLY = ("decoder",)
INIT_COMPILER_OPTIONS = {"xla_backend_optimization_level": 0}


def dummy_inputs(cfg: ModelConfig, batch: int = 1, num_tokens: int = 8):
    s = cfg.image_size
    img = jnp.zeros((batch, s, s, 3), jnp.uint8)
    return (
        img,
        img,
        jnp.zeros((batch, cfg.proprio_dim), jnp.float32),
        jnp.zeros((batch, num_tokens), jnp.int32),
        jnp.ones((batch, num_tokens), bool),
    )


def init_params(cfg: ModelConfig, key, num_tokens: int = 8):
    """All parameters (decoder included): a dict with the top-level keys of `LEEVLA`."""
    return _init_jit(cfg, num_tokens)(key)


def init_fn(cfg: ModelConfig, num_tokens: int = 8):
    """The un-jitted key -> params function."""
    model = LEEVLA(cfg)
    return lambda key: model.init(key, *dummy_inputs(cfg, 1, num_tokens), method=LEEVLA.init_all)[
        "params"
    ]


@functools.lru_cache(maxsize=None)
def _init_jit(cfg: ModelConfig, num_tokens: int):
    # Initialization runs once: XLA's backend optimizations cost 4-8x more compile time than
    # they save here (e.g. tiny: ~5 s instead of ~20-40 s on the 2-core machine).
    return jax.jit(init_fn(cfg, num_tokens), compiler_options=INIT_COMPILER_OPTIONS)


def abstract_params(cfg: ModelConfig):
    """Shapes of all parameters via `jax.eval_shape` (nothing is allocated)."""
    return jax.eval_shape(init_fn(cfg), jax.random.key(0))


def count(tree) -> int:
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(tree)))


def param_counts(cfg: ModelConfig) -> dict[str, int]:
    """Parameter count per top-level component (+ "total", "inference" = total - decoder)."""
    p = abstract_params(cfg)
    out = {k: count(v) for k, v in p.items()}
    out["total"] = sum(out.values())
    out["inference"] = out["total"] - sum(out.get(k, 0) for k in TRAINING_ONLY)
    return out


def published_tower_count(tower: VisionTowerConfig) -> int:
    """Parameters of the full published tower (all layers, final norm, SigLIP MAP head)."""
    s = tower.image_size
    p = jax.eval_shape(
        lambda k: ViTTower(tower, published=True).init(k, jnp.zeros((1, s, s, 3)))["params"],
        jax.random.key(0),
    )
    return count(p)


def inference_params(params):
    """Drop the training-only subtrees (the decoder)."""
    return {k: v for k, v in params.items() if k not in TRAINING_ONLY}


class Policy:
    """Inference wrapper. `apply_tokens` is jittable and batched; `apply` takes one observation
    (or a batch) and a string instruction.

    crop_area: None, or the training crop area (TrainConfig.crop_area when TrainConfig.augment):
    as in OFT, a policy trained on random 0.9-area crops sees the CENTER crop at test time.
    tokenizer_file: None (byte-level tokens, the from-scratch scales) or the `tokenizer.json`
    of a pretrained backbone (a run trained with --backbone keeps a copy in its folder).
    """

    def __init__(
        self,
        cfg: ModelConfig,
        crop_area: float | None = None,
        compiler_options: dict | None = None,
        tokenizer_file: str | None = None,
    ):
        self.cfg = cfg
        self.crop_area = crop_area
        if tokenizer_file is None:
            if cfg.backbone.vocab != tokenizer.VOCAB_SIZE:
                raise ValueError(
                    f"the backbone's vocabulary has {cfg.backbone.vocab} entries, not "
                    f"the byte-level {tokenizer.VOCAB_SIZE}: pass the pretrained "
                    "backbone's tokenizer_file (tokenizer.json)"
                )
            self.tokenizer = tokenizer.ByteTokenizer()
        else:
            from leevla_jax.model.pretrained.tokenizer import HFTokenizer

            self.tokenizer = HFTokenizer(tokenizer_file, vocab_limit=cfg.backbone.vocab)
        self.model = LEEVLA(cfg)
        self._jit_apply = jax.jit(self.apply_tokens, compiler_options=compiler_options)

    def _prepare(self, images):
        if self.crop_area is None:
            return images
        crop = lambda im: image_ops.center_crop_resize(im, self.crop_area)
        return jax.vmap(crop)(image_ops.to_float(images))

    def apply_tokens(self, params, agentview, wrist, proprio, tokens, token_mask):
        """u8[B,H,W,3] x 2, f32[B,8], i32[B,M], bool[B,M] -> actions f32[B,T,F]."""
        return self.model.apply(
            {"params": inference_params(params)},
            self._prepare(agentview),
            self._prepare(wrist),
            proprio,
            tokens,
            token_mask,
        )

    def tokenize(self, instruction: str):
        """-> (i32[M], bool[M]); M rounded up to a multiple of 16 to limit recompilations (the
        backbone's outputs do not depend on the amount of padding)."""
        ids, mask = self.token_table([instruction])
        return ids[0], mask[0]

    def token_table(self, instructions):
        """-> (i32[B, M], bool[B, M]) with one padded length (tokenizer.padded_table)."""
        return tokenizer.padded_table(self.tokenizer, list(instructions))

    def apply(self, params, obs, instruction: str):
        """obs: {"agentview_rgb": u8[(B,)H,W,3], "eye_in_hand_rgb": ..., "proprio": f32[(B,)8]}
        -> actions f32[(B,)T,F] (normalized)."""
        for k in ("agentview_rgb", "eye_in_hand_rgb", "proprio"):
            if k not in obs:
                raise KeyError(f"obs is missing {k!r} (has {sorted(obs)})")
        single = np.ndim(obs["proprio"]) == 1
        add = (lambda x: jnp.asarray(x)[None]) if single else jnp.asarray
        av, wr, pr = add(obs["agentview_rgb"]), add(obs["eye_in_hand_rgb"]), add(obs["proprio"])
        ids, mask = self.tokenize(instruction)
        b = pr.shape[0]
        tok = jnp.broadcast_to(jnp.asarray(ids), (b, ids.shape[0]))
        msk = jnp.broadcast_to(jnp.asarray(mask), (b, mask.shape[0]))
        a = self._jit_apply(params, av, wr, pr, tok, msk)
        return a[0] if single else a


@functools.lru_cache(maxsize=None)
def policy_for(
    cfg: ModelConfig, crop_area: float | None = None, tokenizer_file: str | None = None
) -> Policy:
    return Policy(cfg, crop_area, tokenizer_file=tokenizer_file)
