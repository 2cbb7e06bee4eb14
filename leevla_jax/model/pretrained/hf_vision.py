"""DINOv2 (with or without registers) and SigLIP vision towers from HF directories
(`Dinov2Model`, `Dinov2WithRegistersModel`, `SiglipVisionModel`, or a full `SiglipModel` whose
text tower is skipped) -> `VisionTowerConfig` + the rules that fill `vision/tower_<j>` (SPEC §3).

Prismatic/OpenVLA features: the SECOND-TO-LAST block's output, no final norm, prefix tokens
(DINOv2's class + register tokens) dropped: `feature_layer=-2` (default). `feature_layer=-1` is
the HF `last_hidden_state` (all blocks + final LayerNorm); -k is HF `hidden_states[-k]`.

Load-time transformations (so the Flax tower stays the plain pre-LN ViT of model/vision.py):
- position embeddings are resampled to the target grid with torch's bicubic rule
  (interpolate.py) exactly as the HF model's own `interpolate_pos_encoding` does: plain
  bicubic for `dinov2` and SigLIP, anti-aliased bicubic for `dinov2_with_registers` (which is
  also what timm / Prismatic use);
- DINOv2's class token gets its position embedding added (it is a constant) and becomes
  prefix token 0, the register tokens (no position embedding, as in HF) follow;
- the tower's pixel normalization ((u - mean) / std of u in [0, 1], ImageNet for DINOv2,
  0.5 / 0.5 for SigLIP, or preprocessor_config.json's values) is FOLDED into the patch
  embedding: our encoder feeds x = 2u - 1, and conv(W, (x + 1) / (2 std) - mean / std) + b is
  the conv with W' = W / (2 std_c) and b' = b + sum W (0.5 - mean_c) / std_c (exact: the patch
  conv is VALID with stride = patch, no padding).
"""

from __future__ import annotations

import re

import numpy as np

from leevla_jax.config import VisionTowerConfig
from leevla_jax.model.pretrained.hf_dir import HFCheckpoint
from leevla_jax.model.pretrained.interpolate import resample_grid
from leevla_jax.model.pretrained.report import Mapping, PretrainedLoadError, Rule

DINO_TYPES = ("dinov2", "dinov2_with_registers")
SIGLIP_TYPES = ("siglip_vision_model", "siglip")
SUPPORTED = DINO_TYPES + SIGLIP_TYPES
IMAGENET_MEAN, IMAGENET_STD = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
_GELU = {"gelu": False, "gelu_pytorch_tanh": True, "gelu_new": True}  # -> approximate (tanh)


def _vision_dict(ckpt: HFCheckpoint) -> dict:
    c = ckpt.config
    return c.get("vision_config", {}) if c.get("model_type") == "siglip" else c


def pixel_stats(ckpt: HFCheckpoint) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) f64[3] the tower was trained with."""
    pre = ckpt.preprocessor or {}
    if "image_mean" in pre and "image_std" in pre:
        return np.asarray(pre["image_mean"], np.float64), np.asarray(pre["image_std"], np.float64)
    if ckpt.model_type in DINO_TYPES:
        return np.asarray(IMAGENET_MEAN), np.asarray(IMAGENET_STD)
    return np.full(3, 0.5), np.full(3, 0.5)


def tower_config(ckpt: HFCheckpoint, image_size: int, feature_layer: int = -2) -> VisionTowerConfig:
    """HF config -> our tower at `image_size` px; all unsupported settings in one error."""
    mt, d = ckpt.model_type, ckpt.directory
    if mt not in SUPPORTED:
        raise PretrainedLoadError(
            [
                f"{d}: model_type {mt!r} is not a supported vision tower "
                f"(supported: {list(SUPPORTED)})"
            ]
        )
    c = _vision_dict(ckpt)
    problems = []
    act = c.get("hidden_act", "gelu" if mt in DINO_TYPES else "gelu_pytorch_tanh")
    if act not in _GELU:
        problems.append(f"hidden_act {act!r} (supported: {sorted(_GELU)})")
    if c.get("num_channels", 3) != 3:
        problems.append(f"num_channels {c['num_channels']}")
    width, layers = int(c.get("hidden_size", 768)), int(c.get("num_hidden_layers", 12))
    heads, patch = (
        int(c.get("num_attention_heads", 12)),
        int(c.get("patch_size", 14 if mt in DINO_TYPES else 16)),
    )
    if width % heads:
        problems.append(f"hidden_size {width} not divisible by {heads} heads")
    if mt in DINO_TYPES:
        if c.get("use_swiglu_ffn"):
            problems.append("use_swiglu_ffn = true (DINOv2-g): only the GELU MLP")
        if not c.get("qkv_bias", True):
            problems.append("qkv_bias = false")
        mlp = int(width * c.get("mlp_ratio", 4))
        prefix = 1 + int(c.get("num_register_tokens", 0) if mt == "dinov2_with_registers" else 0)
        layer_scale = True
    else:
        mlp, prefix, layer_scale = int(c.get("intermediate_size", 3072)), 0, False
    if image_size % patch:
        problems.append(f"image_size {image_size} is not a multiple of patch {patch}")
    if not (-layers <= feature_layer <= -1):
        problems.append(f"feature_layer {feature_layer} outside [-{layers}, -1]")
    if problems:
        raise PretrainedLoadError([f"{d} ({mt}): unsupported {p}" for p in problems])
    last = feature_layer == -1
    return VisionTowerConfig(
        width=width,
        layers=layers,
        heads=heads,
        mlp_dim=mlp,
        patch=patch,
        image_size=image_size,
        num_prefix_tokens=prefix,
        layer_scale=layer_scale,
        gelu_approximate=_GELU[act],
        map_head=mt in SIGLIP_TYPES and c.get("vision_use_head", True),
        feature_layers=None if last else layers + feature_layer + 1,
        final_norm=last,
        ln_eps=float(c.get("layer_norm_eps", 1e-6)),
    )


def _fold_patch(w, b, mean, std):
    """torch conv W [O, 3, p, p], b [O] on (u - mean) / std  ->  flax kernel [p, p, 3, O] and
    bias on x = 2u - 1 (module docstring)."""
    a = 1.0 / (2.0 * std)
    c = (0.5 - mean) / std
    w64 = w.astype(np.float64)
    kernel = (w64 * a[None, :, None, None]).transpose(2, 3, 1, 0)
    bias = b.astype(np.float64) + np.einsum("ochw,c->o", w64, c)
    return kernel.astype(np.float32), bias.astype(np.float32)


def _canonical(names, model_type) -> tuple[dict, str]:
    """actual tensor name -> the name the rules use (HF's newer DINOv2 layout and the
    `vision_model.` / `dinov2.` prefixes mapped onto the hub layout without prefix)."""
    out = {}
    for n in names:
        m = re.sub(r"^(vision_model\.|dinov2\.)", "", n)
        if model_type in DINO_TYPES:
            m = (
                m.replace("attention.q_proj", "attention.attention.query")
                .replace("attention.k_proj", "attention.attention.key")
                .replace("attention.v_proj", "attention.attention.value")
                .replace("attention.o_proj", "attention.output.dense")
            )
        out[n] = m
    return out


def tower_mapping(
    ckpt: HFCheckpoint, cfg: VisionTowerConfig, index: int, fold_normalization: bool = True
) -> Mapping:
    mt = ckpt.model_type
    rename = _canonical(ckpt.names(), mt)
    canon = set(rename.values())
    ours = ("vision", f"tower_{index}")
    mean, std = pixel_stats(ckpt) if fold_normalization else (np.full(3, 0.5), np.full(3, 0.5))
    grid = cfg.grid
    rules, skipped = [], {}
    dino = mt in DINO_TYPES

    def patch(w, b):
        k, bb = _fold_patch(w, b, mean, std)
        return {ours + ("patch_embed", "kernel"): k, ours + ("patch_embed", "bias"): bb}

    def put(path, transpose=False):
        return lambda x: {ours + path: x.T if transpose else x}

    if dino:
        rules.append(
            Rule(
                (
                    "embeddings.patch_embeddings.projection.weight",
                    "embeddings.patch_embeddings.projection.bias",
                ),
                patch,
            )
        )
        reg = ("embeddings.register_tokens",) if cfg.num_prefix_tokens > 1 else ()

        def pos_and_prefix(pos, cls, *regs):
            prefix = [cls[0] + pos[0, :1]] + [r[0] for r in regs]
            aa = mt == "dinov2_with_registers"  # as HF's own interpolate_pos_encoding
            return {
                ours + ("pos_embed",): resample_grid(pos[0, 1:], grid, aa)[None],
                ours + ("prefix_tokens",): np.concatenate(prefix, axis=0)[None],
            }

        rules.append(
            Rule(("embeddings.position_embeddings", "embeddings.cls_token") + reg, pos_and_prefix)
        )
        blk = "encoder.layer.{}."
        parts = [
            ("norm1", ("norm1",)),
            ("norm2", ("norm2",)),
            ("attention.attention.query", ("attn", "q_proj")),
            ("attention.attention.key", ("attn", "k_proj")),
            ("attention.attention.value", ("attn", "v_proj")),
            ("attention.output.dense", ("attn", "o_proj")),
            ("mlp.fc1", ("fc1",)),
            ("mlp.fc2", ("fc2",)),
        ]
        final = "layernorm"
        for n in canon:
            if n == "embeddings.mask_token":
                skipped[n] = "mask token (masked-image pretraining only)"
            elif n.startswith("classifier."):
                skipped[n] = "classification head"
    else:
        rules.append(
            Rule(("embeddings.patch_embedding.weight", "embeddings.patch_embedding.bias"), patch)
        )
        rules.append(
            Rule(
                ("embeddings.position_embedding.weight",),
                lambda pos: {ours + ("pos_embed",): resample_grid(pos, grid)[None]},
            )
        )
        blk = "encoder.layers.{}."
        parts = [
            ("layer_norm1", ("norm1",)),
            ("layer_norm2", ("norm2",)),
            ("self_attn.q_proj", ("attn", "q_proj")),
            ("self_attn.k_proj", ("attn", "k_proj")),
            ("self_attn.v_proj", ("attn", "v_proj")),
            ("self_attn.out_proj", ("attn", "o_proj")),
            ("mlp.fc1", ("fc1",)),
            ("mlp.fc2", ("fc2",)),
        ]
        final = "post_layernorm"
        for n in canon:
            if n.startswith("head."):
                skipped[n] = "SigLIP attention-pooling (MAP) head: pooled output not used"
            elif n.startswith("text_model.") or n in ("logit_scale", "logit_bias"):
                skipped[n] = "SigLIP text tower / contrastive logit parameters"
    for i in range(cfg.used_layers):
        hf, b = blk.format(i), ("block_" + str(i),)
        for h, o in parts:
            is_norm = o[0].startswith("norm")
            rules.append(
                Rule(
                    (f"{hf}{h}.weight",),
                    put(b + o + ("scale" if is_norm else "kernel",), not is_norm),
                )
            )
            rules.append(Rule((f"{hf}{h}.bias",), put(b + o + ("bias",))))
        if dino:
            rules.append(Rule((f"{hf}layer_scale1.lambda1",), put(b + ("ls1",))))
            rules.append(Rule((f"{hf}layer_scale2.lambda1",), put(b + ("ls2",))))
    for n in canon:
        m = re.match(blk.replace(".", r"\.").replace("{}", r"(\d+)"), n)
        if m and int(m.group(1)) >= cfg.used_layers:
            skipped[n] = (
                f"block after the feature layer (features = output of block "
                f"{cfg.used_layers - 1}, Prismatic's second-to-last layer)"
            )
    if cfg.final_norm:
        rules.append(Rule((f"{final}.weight",), put(("final_norm", "scale"))))
        rules.append(Rule((f"{final}.bias",), put(("final_norm", "bias"))))
    else:
        for n in (f"{final}.weight", f"{final}.bias"):
            skipped[n] = "final norm (features are taken before it)"
    return Mapping(
        ckpt.directory, f"{mt} tower {index}", tuple(rules), skipped, covers=(ours,), rename=rename
    )
