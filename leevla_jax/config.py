"""Frozen dataclass configs of the LEEVLA model and its training, and the named scales (SPEC §3, §6).

`RunConfig` is a whole run (model, train with its `aux` losses, data, eval, pretrained, mesh; each
field in one place, docs/TRAINING.md); train.py's command line is generated from it (tyro).
`SCALES[name]` gives a `ModelConfig`; `TRAIN_DEFAULTS[name]` the matching `TrainConfig`;
`run_preset(name)` the RunConfig of `--scale name`. `config_to_dict` / `model_config_from_dict`
/ `train_config_from_dict` / `run_config_to_json` / `run_config_from_json` round-trip them
through JSON (no pickle anywhere; older layouts migrate).

Scales:
  tiny        tests: a few thousand parameters' worth of shapes, compiles and runs in seconds.
  mini        the default, trained from scratch on a 2-core CPU: 64x64 images, a small ConvNet
              whose 4x4 feature-map cells are the patches (16 tokens per view), one action token
              per chunk step, byte-level vocabulary grouped 8 bytes per backbone token
              (docs/MODEL.md; `MINI_VIT` is the earlier ViT patch-8 `mini`).
  mini-paper  LEEVLA-mini's shapes: Qwen2.5-0.5B backbone, DINOv2-L/14 + SigLIP-SO400M/14 fused
              vision (d0 = 1024 + 1152 = 2176) at 224 px (256 patches per view).
  large-paper LEEVLA-large's shapes: Llama-2-7B backbone, OpenVLA's (Prismatic) fused
              DINOv2-L/14 + SigLIP-SO400M/14 vision stack at 224 px.
The paper scales are for accelerators; on CPU they are only shape-checked (`jax.eval_shape`).
"""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any, Literal

import tyro
from tyro.conf import arg

from leevla_jax.data.tokenizer import VOCAB_SIZE

# Short command-line aliases of config fields (train.py; `--train.lr` is always accepted too).
_alias = lambda *names: arg(aliases=names)  # noqa: E731

# --------------------------------------------------------------------------------------------
# Model configs
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class VisionTowerConfig:
    """One ViT tower (pre-LN blocks: LN -> MHSA -> +, LN -> GELU MLP -> +).

    `feature_layers` = how many blocks run to produce the patch features: Prismatic/OpenVLA take
    the second-to-last layer's output (`layers - 1` blocks, no final norm); from-scratch towers
    use all blocks followed by the final LayerNorm (`final_norm=True`).
    """

    width: int
    layers: int
    heads: int
    mlp_dim: int
    patch: int
    image_size: int
    num_prefix_tokens: int = 0  # class token (+ register tokens), dropped from the output
    layer_scale: bool = False  # DINOv2 LayerScale
    gelu_approximate: bool = False  # SigLIP uses the tanh GELU
    map_head: bool = False  # SigLIP's attention-pooling head (published count only)
    feature_layers: int | None = None  # None -> all layers
    final_norm: bool = True  # LayerNorm on the features (False for second-to-last layer)
    ln_eps: float = 1e-6

    @property
    def grid(self) -> int:
        return self.image_size // self.patch

    @property
    def num_patches(self) -> int:
        return self.grid * self.grid

    @property
    def used_layers(self) -> int:
        return self.layers if self.feature_layers is None else self.feature_layers


@dataclasses.dataclass(frozen=True)
class ConvTowerConfig:
    """A small from-scratch ConvNet (GroupNorm, ReLU) whose final feature-map cells are the
    "patches": a 3x3 stem of stride `stem_stride`, one stride-2 3x3 conv per entry of
    `channels`, `blocks` residual blocks at the final resolution, a 1x1 conv to `width` (d0), a
    learned position embedding and a final LayerNorm. 64 px with three stages -> an 8x8 map = 64
    tokens per view, as the ViT with patch 8 (docs/MODEL.md). DPP, SDG, k-means, P2P and MC act
    on these cells unchanged. `stem_stride` 2 takes a 2x larger image into the same cells for
    about the cost of the stride-1 net: the stem is the only layer that sees the extra pixels.

    `keypoints` K > 0 adds spatial-softmax keypoints (Levine et al. 2016, as in robomimic and
    Diffusion Policy): a 1x1 conv maps the output of conv stage `keypoint_stage` to K maps, each
    map's softmax over its positions gives an expected (x, y) in [-1, 1], and a linear map of the
    2K coordinates is added to every cell before the position embedding. The cells stay the
    patches (their count is unchanged); the keypoints give them positions finer than a cell.
    """

    width: int
    channels: tuple[int, ...]
    image_size: int
    stem: int = 16
    blocks: int = 1
    groups: int = 8
    kind: str = "conv"  # JSON tag (ViT towers have none)
    # Left out of `config_to_dict` at 1, so configs and golden manifests written before it match.
    stem_stride: int = dataclasses.field(default=1, metadata={"omit_if_default": True})
    keypoints: int = dataclasses.field(default=0, metadata={"omit_if_default": True})
    keypoint_stage: int = dataclasses.field(default=1, metadata={"omit_if_default": True})

    def __post_init__(self):
        if self.stem_stride not in (1, 2):
            raise ValueError(f"stem_stride must be 1 or 2, got {self.stem_stride}")
        if self.keypoints < 0:
            raise ValueError(f"keypoints must be >= 0, got {self.keypoints}")
        if self.keypoints and not 0 <= self.keypoint_stage < len(self.channels):
            raise ValueError(
                f"keypoint_stage {self.keypoint_stage} is not a conv stage "
                f"(there are {len(self.channels)})"
            )
        if self.image_size % self.downsample:
            raise ValueError(
                f"image_size {self.image_size} is not divisible by {self.downsample} "
                f"(stem stride {self.stem_stride}, then one halving for each of the "
                f"{len(self.channels)} conv stages)"
            )
        for c in (self.stem, *self.channels, self.width):
            if c % self.groups:
                raise ValueError(f"conv channels {c} are not a multiple of groups={self.groups}")

    @property
    def downsample(self) -> int:
        """Image pixels per feature-map cell along one side."""
        return self.stem_stride * 2 ** len(self.channels)

    @property
    def grid(self) -> int:
        return self.image_size // self.downsample

    @property
    def num_patches(self) -> int:
        return self.grid * self.grid


@dataclasses.dataclass(frozen=True)
class VisionConfig:
    """E_v: one or more towers applied to the same image, features concatenated channel-wise."""

    towers: tuple[VisionTowerConfig | ConvTowerConfig, ...]

    @property
    def d0(self) -> int:
        return sum(t.width for t in self.towers)

    @property
    def num_patches(self) -> int:
        n = {t.num_patches for t in self.towers}
        if len(n) != 1:
            raise ValueError(f"fused towers must give the same number of patches, got {sorted(n)}")
        return n.pop()

    @property
    def image_size(self) -> int:
        s = {t.image_size for t in self.towers}
        if len(s) != 1:
            raise ValueError(f"fused towers must share the image size, got {sorted(s)}")
        return s.pop()


@dataclasses.dataclass(frozen=True)
class BackboneConfig:
    """Qwen2-style transformer (RMSNorm, RoPE, GQA with optional q/k/v biases, SwiGLU)."""

    hidden: int
    layers: int
    heads: int
    kv_heads: int
    ffn: int
    vocab: int = VOCAB_SIZE
    qkv_bias: bool = True
    rope_theta: float = 1e6
    rms_eps: float = 1e-6
    tied_embeddings: bool = True  # informational: no LM head is instantiated (no LM loss)
    # LoRA on the attention / MLP projections (model/lora.py; OpenVLA-OFT used rank 32,
    # alpha min(rank, 16)). 0 = off. Left out of `config_to_dict` at their defaults, so configs
    # and golden manifests written before these options existed are unchanged.
    lora_rank: int = dataclasses.field(default=0, metadata={"omit_if_default": True})
    lora_alpha: float = dataclasses.field(default=16.0, metadata={"omit_if_default": True})

    @property
    def head_dim(self) -> int:
        return self.hidden // self.heads


@dataclasses.dataclass(frozen=True)
class DecoderConfig:
    """Future Feature Decoder D (training only): causal Qwen2-style blocks at the backbone width."""

    layers: int
    heads: int
    kv_heads: int
    ffn: int


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    name: str
    vision: tyro.conf.Suppress[VisionConfig]  # not flags (a tuple of towers): --model-config
    backbone: BackboneConfig
    decoder: DecoderConfig
    chunk: int = 8  # T
    action_dim: int = 7  # F
    proprio_dim: int = 8
    head_blocks: int = 2  # residual blocks of the OFT action head
    # Action tokens per chunk step: None = F (OFT's T*F empty tokens); 1 = one token per step, its
    # hidden state decoded into all F dims by the action head (a `mini` choice, docs/MODEL.md).
    action_tokens_per_step: int | None = dataclasses.field(
        default=None, metadata={"omit_if_default": True}
    )
    # Language bytes per backbone token: g consecutive token embeddings are concatenated and
    # projected back to d ("lang_proj"), so the backbone sees ceil(M/g) language tokens. 1 = off.
    lang_group: int = dataclasses.field(default=1, metadata={"omit_if_default": True})

    def __post_init__(self):
        if self.lang_group not in (1, 2, 4, 8, 16):
            # The byte tokenizer pads to a multiple of 16: groups that divide 16 keep the model's
            # output independent of the amount of padding.
            raise ValueError(f"lang_group must be 1, 2, 4, 8 or 16, got {self.lang_group}")
        if self.action_tokens_per_step is not None and not (
            1 <= self.action_tokens_per_step <= self.action_dim
        ):
            raise ValueError(
                f"action_tokens_per_step must be in [1, {self.action_dim}] or None, "
                f"got {self.action_tokens_per_step}"
            )

    @property
    def num_vision_tokens(self) -> int:
        """N = 2 * N_v (third-person view first, then wrist view)."""
        return 2 * self.vision.num_patches

    @property
    def tokens_per_step(self) -> int:
        return (
            self.action_dim if self.action_tokens_per_step is None else self.action_tokens_per_step
        )

    @property
    def num_action_tokens(self) -> int:
        return self.chunk * self.tokens_per_step

    def num_lang_tokens(self, num_tokens: int) -> int:
        """Backbone language slots for M instruction tokens."""
        return -(-num_tokens // self.lang_group)

    @property
    def image_size(self) -> int:
        return self.vision.image_size

    def seq_len(self, num_lang: int) -> int:
        """Backbone sequence length: [vision N ; proprio 1 ; language ; action tokens]."""
        return self.num_vision_tokens + 1 + self.num_lang_tokens(num_lang) + self.num_action_tokens


# Published tower shapes (SPEC §3). Features = second-to-last layer, no final norm (Prismatic).
DINOV2_L14 = VisionTowerConfig(
    width=1024,
    layers=24,
    heads=16,
    mlp_dim=4096,
    patch=14,
    image_size=224,
    num_prefix_tokens=5,  # class token + 4 registers (OpenVLA uses dinov2 ViT-L/14 "reg4")
    layer_scale=True,
    feature_layers=23,
    final_norm=False,
)
SIGLIP_SO400M14 = VisionTowerConfig(
    width=1152,
    layers=27,
    heads=16,
    mlp_dim=4304,
    patch=14,
    image_size=224,
    num_prefix_tokens=0,
    gelu_approximate=True,
    map_head=True,
    feature_layers=26,
    final_norm=False,
)

QWEN25_05B = BackboneConfig(
    hidden=896,
    layers=24,
    heads=14,
    kv_heads=2,
    ffn=4864,
    vocab=151936,
    qkv_bias=True,
    rope_theta=1e6,
    rms_eps=1e-6,
    tied_embeddings=True,
)
LLAMA2_7B = BackboneConfig(
    hidden=4096,
    layers=32,
    heads=32,
    kv_heads=32,
    ffn=11008,
    vocab=32000,
    qkv_bias=False,
    rope_theta=1e4,
    rms_eps=1e-5,
    tied_embeddings=False,
)

# Published parameter counts the paper scales are checked against (SPEC §3).
PUBLISHED_PARAMS = {
    "qwen2.5-0.5b": 494e6,
    "llama-2-7b": 6.74e9,
    "dinov2-vit-l14": 304e6,
    "siglip-so400m14": 428e6,
}

SCALES: dict[str, ModelConfig] = {
    "tiny": ModelConfig(
        name="tiny",
        vision=VisionConfig(
            (VisionTowerConfig(width=16, layers=1, heads=2, mlp_dim=32, patch=8, image_size=16),)
        ),
        backbone=BackboneConfig(hidden=32, layers=2, heads=4, kv_heads=2, ffn=64),
        decoder=DecoderConfig(layers=1, heads=4, kv_heads=2, ffn=64),
        chunk=2,
        action_dim=7,
    ),
    # A ConvNet whose 4x4 cells are the patches (16 tokens per view), one action token per chunk
    # step and 8 language bytes per token: a 47-token sequence instead of the ViT's 233, and the
    # lowest held-out L1 at equal wall-clock in the design search (docs/RESULTS.md). `MINI_VIT`
    # is the ViT alternative (the search's "vit" row). Since session 24 the stem has stride 2
    # and three stages follow (the same 4x4 cells): the step costs 0.56x, so the 45-minute
    # budget trains ~1.8x the steps (`MINI_STRIDE1` is the earlier tower).
    "mini": ModelConfig(
        name="mini",
        vision=VisionConfig(
            (
                ConvTowerConfig(
                    width=128, channels=(32, 64, 128), image_size=64, stem=16, stem_stride=2
                ),
            )
        ),
        backbone=BackboneConfig(hidden=128, layers=4, heads=4, kv_heads=2, ffn=512),
        decoder=DecoderConfig(layers=1, heads=4, kv_heads=2, ffn=256),
        chunk=8,
        action_dim=7,
        action_tokens_per_step=1,
        lang_group=8,
    ),
    "mini-paper": ModelConfig(
        name="mini-paper",
        vision=VisionConfig((DINOV2_L14, SIGLIP_SO400M14)),
        backbone=QWEN25_05B,
        decoder=DecoderConfig(layers=2, heads=14, kv_heads=2, ffn=4864),
        chunk=8,
        action_dim=7,
    ),
    "large-paper": ModelConfig(
        name="large-paper",
        vision=VisionConfig((DINOV2_L14, SIGLIP_SO400M14)),
        backbone=LLAMA2_7B,
        decoder=DecoderConfig(layers=2, heads=32, kv_heads=32, ffn=11008),
        chunk=8,
        action_dim=7,
    ),
}


# The `mini` tower of sessions 6-23: a stride-1 stem and four stride-2 stages (16-32-64-128-128).
MINI_STRIDE1 = dataclasses.replace(
    SCALES["mini"],
    vision=VisionConfig(
        (ConvTowerConfig(width=128, channels=(32, 64, 128, 128), image_size=64, stem=16),)
    ),
)

MINI_VIT = dataclasses.replace(
    SCALES["mini"],
    vision=VisionConfig(
        (VisionTowerConfig(width=128, layers=4, heads=4, mlp_dim=256, patch=8, image_size=64),)
    ),
    action_tokens_per_step=None,
    lang_group=1,
)


def get_scale(name: str) -> ModelConfig:
    if name not in SCALES:
        raise ValueError(f"unknown scale {name!r}; valid scales: {sorted(SCALES)}")
    return SCALES[name]


# --------------------------------------------------------------------------------------------
# Training config
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AuxLossConfig:
    """Hyperparameters and ablation switches of DGDP + SFFG.

    Defaults the paper fixes: k=10, m=5 (K, M of Eq. pos_set), alpha=1. Defaults the paper leaves
    out (documented in docs/LOSSES.md): num_clusters L=16, kmeans_iters=10, tau_c=0.1, tau=1.0,
    delta=0.25, tau_gain=None (= tau).
    Switches (SPEC §2): use_dpp=use_sdg=False -> weights are α alone; use_dpp without use_sdg ->
    β = sigmoid(θ); use_alpha=False -> α = 0; reorder=False -> raster order ("w/o reorder").
    SDG only modulates DPP's θ, so use_sdg without use_dpp is rejected.
    """

    num_clusters: int = 16  # L, k-means clusters of the future features (P2P order)
    kmeans_iters: int = 10  # Lloyd iterations after k-means++ seeding
    k: int = 10  # K: nearest neighbours of the MC positive set
    m: int = 5  # M: mutual neighbours kept of the K
    tau_c: float = 0.1  # τ_c, InfoNCE temperature of the MC loss
    tau: float = 1.0  # τ, SDG temperature
    delta: float = 0.25  # δ, SDG drift margin
    tau_gain: float | None = None  # SDG gain temperature (None = tau)
    alpha: float = 1.0  # α, the P2P weight's constant part
    use_p2p: Annotated[bool, _alias("--p2p")] = True  # the P2P future-feature loss
    use_mc: Annotated[bool, _alias("--mc")] = True  # the mutual-contrastive loss
    use_dpp: Annotated[bool, _alias("--dpp")] = True  # DPP patch weights θ (SDG needs it)
    use_sdg: Annotated[bool, _alias("--sdg")] = True  # SDG modulation of θ
    use_alpha: Annotated[bool, _alias("--alpha")] = True  # α in the weights (off: α = 0)
    reorder: Annotated[bool, _alias("--reorder")] = True  # k-means P2P order (off: raster)
    mc_logits: str = "pred"  # MC logits: "pred" or "pred_target"

    def __post_init__(self):
        if self.use_sdg and not self.use_dpp:
            raise ValueError("AuxLossConfig: use_sdg=True needs use_dpp=True (SDG modulates θ)")
        if self.mc_logits not in ("pred", "pred_target"):
            raise ValueError(
                f"AuxLossConfig.mc_logits must be 'pred' or 'pred_target', got {self.mc_logits!r}"
            )
        if self.num_clusters < 1 or self.kmeans_iters < 0:
            raise ValueError("AuxLossConfig: num_clusters >= 1 and kmeans_iters >= 0 required")

    @property
    def effective_alpha(self) -> float:
        return self.alpha if self.use_alpha else 0.0


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Optimizer, loss weights, ablation switches and augmentation (SPEC §6, paper Eq. 11).

    λ1 = 1 as in OFT. λ2, λ3 (the paper gives no values) default to 1.0 and 0.1: with τ_c = 0.1
    the InfoNCE term starts near log(N) ≈ 5 at N = 128, so 0.1 keeps it of the order of L_P2P
    (≤ 2(α+1)) and L_action (~0.5) at initialization.
    """

    steps: Annotated[int, _alias("--steps")] = 2000  # optimizer steps in all
    batch_size: Annotated[int, _alias("--batch-size")] = 32  # global batch (all devices)
    seed: Annotated[int, _alias("--seed")] = 0  # parameters, batches, step keys
    lr: Annotated[float, _alias("--lr")] = 3e-4  # peak learning rate
    warmup_steps: int = 100  # linear warm-up to lr
    end_lr_fraction: float = 0.05  # cosine decay to lr * end_lr_fraction
    weight_decay: float = 0.01  # AdamW decoupled weight decay
    b1: float = 0.9  # AdamW β1
    b2: float = 0.95  # AdamW β2
    grad_clip: float = 1.0  # global gradient-norm clip
    ema_decay: float = 0.99  # target encoder; 1.0 = frozen (pretrained E_v)
    # > 0: also keep an EMA of all parameters with this decay (Polyak averaging, as Diffusion
    # Policy evaluates); evaluation then uses it (eval.py --weights). 0 = off.
    policy_ema: float = 0.0
    lambda_action: float = 1.0  # λ1
    lambda_p2p: float = 1.0  # λ2
    lambda_mc: float = 0.1  # λ3
    # DGDP + SFFG hyperparameters and the ablation switches (SPEC §2).
    aux: AuxLossConfig = AuxLossConfig()
    # > 0: the auxiliary path (EMA target encoder on t and t+T, k-means, decoder, DGDP, P2P, MC)
    # sees only the first `aux_batch` samples of each batch (a random subset: batches are drawn
    # at random), so L_P2P and L_MC are means over those. 0 = every sample (SPEC §6). A
    # throughput knob: 8 of 16 saves 11 % of the `mini` step (docs/TRAINING.md).
    aux_batch: int = dataclasses.field(default=0, metadata={"omit_if_default": True})
    # OFT-style augmentation (random_resized_crop scale 0.9 ratio 1, colour jitter).
    augment: bool = True  # augmentation on (evaluation then centre-crops)
    crop_area: float = 0.9  # random_resized_crop area fraction
    # > 0: DrQ's random shift instead of the resized crop (edge-pad by this many pixels, crop
    # back to H x W at a random integer offset); evaluation then sees the whole image.
    shift_pixels: int = 0
    brightness: float = 0.2  # colour jitter ranges
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.05
    # Checkpointing / logging.
    save_every: Annotated[int, _alias("--save-every")] = 500  # checkpoint period (steps)
    keep_checkpoints: int = 3  # newest checkpoints kept
    log_every: int = 10  # metrics.jsonl / TensorBoard period (steps)

    @property
    def use_decoder(self) -> bool:
        """The Future Feature Decoder is only run when one of its losses is on."""
        return self.aux.use_p2p or self.aux.use_mc

    @property
    def inference_crop_area(self) -> float | None:
        """The centre crop evaluation applies: the training crop's area after the resized-crop
        augmentation (OFT), none after the random shift or without augmentation."""
        return self.crop_area if self.augment and self.shift_pixels == 0 else None

    def aux_loss_config(self) -> AuxLossConfig:
        """`self.aux` (interface (D)'s `losses.AuxLossConfig`)."""
        return self.aux


TRAIN_DEFAULTS: dict[str, TrainConfig] = {
    "tiny": TrainConfig(
        steps=20,
        batch_size=4,
        warmup_steps=2,
        save_every=5,
        log_every=1,
        aux=AuxLossConfig(num_clusters=4, k=3, m=2, kmeans_iters=3),
    ),
    # steps=6000 applies only with the time budget off (`--steps N` or `--budget-min 0`): the
    # `mini` run's budget (BUDGET_DEFAULTS) sets its steps to what fits in 45 minutes on the
    # machine at hand (docs/TRAINING.md). Longer schedules kept lowering held-out L1 and raising
    # success (sessions 18-19). Peak lr 3e-4: lower held-out L1 than 5e-4, 1e-3 and 2e-4 at
    # equal steps.
    "mini": TrainConfig(batch_size=16, steps=6000, warmup_steps=50, lr=3e-4, save_every=1000),
    "mini-paper": TrainConfig(lr=2e-5, steps=20000, batch_size=64, ema_decay=1.0),
    "large-paper": TrainConfig(lr=5e-4, steps=50000, batch_size=64, ema_decay=1.0),
}

# Demonstrations and the final evaluation per scale: (demos per task, eval episodes per task).
DATA_DEFAULTS = {"tiny": (2, 1), "mini": (50, 10), "mini-paper": (50, 10), "large-paper": (50, 10)}

# How a scale's policy executes its chunks in evaluation (EvalConfig.replan_every; absent = the
# whole chunk, the LIBERO / OpenVLA-OFT protocol). `mini` re-queries every 4 of its 8 steps: on
# every checkpoint of its recipe measured, 3,493 to 24,000 steps, that solved more of the same
# design-search episodes than the whole chunk, +3.4 to +15 points (docs/EVALUATION.md).
REPLAN_DEFAULTS = {"mini": 4}


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """The demonstrations: collected (or reused) under ROOT/<image px>/<suite>/."""

    root: Annotated[str, _alias("--data")] = "data"  # demonstration cache folder
    suite: Annotated[str, _alias("--suite")] = "goal"  # suite to train on, or 'all'
    tasks: Annotated[tuple[str, ...] | None, _alias("--tasks")] = None  # a subset of its tasks
    demos_per_task: Annotated[int, _alias("--demos")] = 50  # successful demos per task
    dart_noise: Annotated[float, _alias("--dart-noise")] = 0.0  # DART std (CollectConfig), 0 off

    def folder(self, image_size: int) -> str:
        """ROOT/<px>px (ROOT/<px>px-dart<std> for a DART collection, whose labels differ)."""
        import os

        tag = f"{image_size}px" + (f"-dart{self.dart_noise:g}" if self.dart_noise > 0 else "")
        return os.path.join(self.root, tag)


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """The closed-loop evaluation at the end of training (eval.py, one seed), and how the run's
    policy executes its chunks there and in `eval.py` (which records it in results.json)."""

    episodes: Annotated[int, _alias("--eval-episodes")] = 10  # episodes per task; 0 skips it
    # Query the policy every K steps and execute the first K actions of each chunk (1 <= K <= T;
    # None: the whole chunk, the LIBERO / OpenVLA-OFT protocol). eval.py uses it unless given
    # --replan-every / --temporal-ensemble; the scale's default: REPLAN_DEFAULTS.
    replan_every: Annotated[int | None, _alias("--eval-replan-every")] = dataclasses.field(
        default=None, metadata={"omit_if_default": True}
    )


@dataclasses.dataclass(frozen=True)
class BudgetConfig:
    """A wall-clock budget for the whole of train.py: collection, training, final evaluation.

    On: the run trains its first `train.warmup_steps` steps (the probe: the learning rate of
    those steps does not depend on the step count), measures their median wall time, sets
    `train.steps` to what fits in the minutes left after the final evaluation's reserve and one
    more compile, and continues from the probe's checkpoint (training/budget.py). config.json
    records the chosen steps and the measurements ("budget_plan"); `--steps N` reproduces the
    run. An explicit `--steps` turns the budget off, and a resumed run keeps its steps. When
    the machine slows down during the run, training stops, saved, once only `eval_floor_min`
    minutes, stretched by the recent steps' slowdown against the probe's, are left
    ("stopped_at_step" in the plan; `--resume` finishes the schedule).
    """

    minutes: Annotated[float, _alias("--budget-min")] = 0.0  # 0 = off: train.steps as given
    eval_reserve_min: float = 8.0  # wall minutes the plan keeps for the final evaluation
    eval_floor_min: float = 4.0  # training stops when only these (at most the reserve) are left


@dataclasses.dataclass(frozen=True)
class PretrainedConfig:
    """Start from Hugging Face weights (docs/PRETRAINED.md); all empty = from scratch."""

    backbone: Annotated[str | None, _alias("--backbone")] = None  # Qwen2/Llama model folder
    vision: Annotated[tuple[str, ...], _alias("--vision")] = ()  # DINOv2/SigLIP folders, fused
    lora_rank: Annotated[int, _alias("--lora-rank")] = 0  # LoRA on the backbone (0 = off)

    @property
    def used(self) -> bool:
        return bool(self.backbone or self.vision or self.lora_rank)


@dataclasses.dataclass(frozen=True)
class MeshConfig:
    """The device mesh of training (training/sharding.py `make_run_mesh`); config.json
    records it, a resume that contradicts it is refused."""

    kind: Annotated[Literal["auto", "single", "data", "fsdp"], _alias("--mesh")] = (
        "auto"  # auto (data parallel when several devices), single, data, fsdp
    )
    fsdp: Annotated[int | None, _alias("--fsdp")] = (
        None  # with --mesh fsdp: devices per FSDP group (default all)
    )
    # JAX devices the CPU is split into (`jax_num_cpu_devices`; 1 = JAX's own count; no effect
    # on an accelerator's devices): with `--mesh auto` the step is then data parallel over
    # them, each device's share of the batch on its own thread, which keeps 2 cores busier than
    # one device's intra-op parallelism (mini's step 0.85x on 2 cores, docs/RESULTS.md s. 25).
    cpu_devices: Annotated[int, _alias("--cpu-devices")] = 1


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Everything a training run's result depends on; config.json records it."""

    scale: str = "mini"  # preset: tiny, mini, mini-paper, large-paper
    model: ModelConfig = SCALES[
        "mini"
    ]  # the scale's (or --model-config FILE's), then --model.* flags
    train: TrainConfig = TrainConfig()
    data: DataConfig = DataConfig()
    eval: EvalConfig = EvalConfig()
    pretrained: PretrainedConfig = PretrainedConfig()
    mesh: MeshConfig = MeshConfig()
    budget: BudgetConfig = BudgetConfig()


# The wall-clock budget of `train.py --scale NAME` (BudgetConfig; absent = off): `mini` is the
# 45-minute run of issue 17, whose success rises with every training step it can afford
# (docs/RESULTS.md sessions 18-19), so its step count is what the machine fits in 45 minutes.
BUDGET_DEFAULTS = {"mini": BudgetConfig(minutes=45.0)}

# `mini` trains on the 2-core CPU of issue 17: two CPU devices, data parallel (MeshConfig).
MESH_DEFAULTS = {"mini": MeshConfig(cpu_devices=2)}


def run_preset(scale: str) -> RunConfig:
    """`--scale NAME`: the scale's model, TrainConfig and data / evaluation sizes."""
    demos, episodes = DATA_DEFAULTS[scale]
    return RunConfig(
        scale=scale,
        model=get_scale(scale),
        train=TRAIN_DEFAULTS[scale],
        data=DataConfig(demos_per_task=demos),
        eval=EvalConfig(episodes=episodes, replan_every=REPLAN_DEFAULTS.get(scale)),
        mesh=MESH_DEFAULTS.get(scale, MeshConfig()),
        budget=BUDGET_DEFAULTS.get(scale, BudgetConfig()),
    )


ABLATION_FLAGS = ("p2p", "mc", "dpp", "sdg", "alpha", "reorder")
ABLATION_FIELDS = {
    "p2p": "use_p2p",
    "mc": "use_mc",
    "dpp": "use_dpp",
    "sdg": "use_sdg",
    "alpha": "use_alpha",
    "reorder": "reorder",
}  # --no-NAME -> AuxLossConfig field


def with_ablations(cfg: TrainConfig, disabled: tuple[str, ...] | list[str]) -> TrainConfig:
    """`disabled` e.g. ("mc", "reorder") -> the config with `use_mc=False, reorder=False`."""
    updates = {}
    for name in disabled:
        if name not in ABLATION_FLAGS:
            raise ValueError(f"unknown ablation {name!r}; valid: {list(ABLATION_FLAGS)}")
        updates[ABLATION_FIELDS[name]] = False
        if name == "dpp":  # SDG only modulates DPP's θ: --no-dpp turns SDG off too (weights = α)
            updates["use_sdg"] = False
    return dataclasses.replace(cfg, aux=dataclasses.replace(cfg.aux, **updates))


# --------------------------------------------------------------------------------------------
# JSON round trip
# --------------------------------------------------------------------------------------------


def config_to_dict(cfg: Any) -> dict:
    """Nested plain dict of a config dataclass, ready for `json.dump` (`dataclasses.asdict`,
    except that fields marked `omit_if_default` are left out while at their default)."""
    return _to_dict(cfg)


def _to_dict(obj: Any) -> Any:
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if f.metadata.get("omit_if_default") and v == f.default:
                continue
            out[f.name] = _to_dict(v)
        return out
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_dict(v) for v in obj)
    if isinstance(obj, dict):
        return {k: _to_dict(v) for k, v in obj.items()}
    return obj


def flat_train_dict(cfg: TrainConfig) -> dict:
    """TrainConfig as one flat dict, its `aux` fields beside the others (the layout of the golden
    manifests' "train" entry, which the PyTorch mirror reads)."""
    d = config_to_dict(cfg)
    return {**d, **d.pop("aux")}


def _tower(d: dict) -> VisionTowerConfig | ConvTowerConfig:
    if d.get("kind") == "conv":
        return ConvTowerConfig(**dict(d, channels=tuple(d["channels"])))
    return VisionTowerConfig(**d)


def model_config_from_dict(d: dict) -> ModelConfig:
    try:
        return ModelConfig(
            name=d["name"],
            vision=VisionConfig(tuple(_tower(t) for t in d["vision"]["towers"])),
            backbone=BackboneConfig(**d["backbone"]),
            decoder=DecoderConfig(**d["decoder"]),
            **{
                k: d[k]
                for k in (
                    "chunk",
                    "action_dim",
                    "proprio_dim",
                    "head_blocks",
                    "action_tokens_per_step",
                    "lang_group",
                )
                if k in d
            },
        )
    except (KeyError, TypeError) as e:
        raise ValueError(f"bad model config dict: {e}") from e


def model_config_from_file(path: str) -> ModelConfig:
    """A ModelConfig JSON file: bare, or a run's config.json (its "model" entry). Raises
    OSError / ValueError (json.JSONDecodeError is one) naming what is wrong."""
    import json

    with open(path) as f:
        raw = json.load(f)
    return model_config_from_dict(raw.get("model", raw))


def train_config_from_dict(d: dict) -> TrainConfig:
    """A TrainConfig from its dict. The layout before `aux` (config.json files of earlier
    runs: the AuxLossConfig fields flat in "train", use_sdg possibly true with use_dpp false,
    which meant SDG off) is migrated; unknown keys are refused by name."""
    d = dict(d)
    aux_names = {f.name for f in dataclasses.fields(AuxLossConfig)}
    flat = {k: d.pop(k) for k in list(d) if k in aux_names}
    if flat:
        if "aux" in d:
            raise ValueError(f"TrainConfig keys {sorted(flat)} belong in 'aux'")
        flat["use_sdg"] = flat.get("use_sdg", True) and flat.get("use_dpp", True)
        d["aux"] = flat
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown TrainConfig keys: {unknown}")
    aux = d.get("aux", {})
    unknown = sorted(set(aux) - aux_names)
    if unknown:
        raise ValueError(f"unknown TrainConfig.aux keys: {unknown}")
    return TrainConfig(**dict(d, aux=AuxLossConfig(**aux)))


def run_config_to_json(run: RunConfig, dataset: dict | None = None) -> dict:
    """config.json's dict: {"scale", "model", "train", "data": {root, suite, tasks,
    demos_per_task, **dataset (dir, frames, max_tokens)}, "eval", "pretrained" (when used),
    "mesh"}."""
    d = config_to_dict(run)
    d["data"] = dict(
        d["data"], tasks=list(run.data.tasks) if run.data.tasks else None, **(dataset or {})
    )
    d["pretrained"] = dict(d["pretrained"], vision=list(run.pretrained.vision))
    if not run.pretrained.used:
        del d["pretrained"]
    return d


def _old_data_root(data: dict) -> tuple[str, tuple[str, ...] | None]:
    """(root, tasks) of a "data" entry written before they were recorded: only "dir", which is
    ROOT/<px>/<suite> (ROOT/<px> for 'all') or the list ROOT/<px>/<suite>/<task>_demo.hdf5 of a
    --tasks run."""
    import os

    d = data["dir"]
    if isinstance(d, list):
        tasks = tuple(os.path.basename(f)[: -len("_demo.hdf5")] for f in d)
        return os.path.dirname(os.path.dirname(os.path.dirname(d[0]))), tasks
    for _ in range(1 if data.get("suite") == "all" else 2):
        d = os.path.dirname(d)
    return d, None


def run_config_from_json(raw: dict) -> RunConfig:
    """The RunConfig of a config.json dict. Older files load: a flat "train" (aux fields
    beside the others, train_config_from_dict migrates it), no data.root / data.tasks (derived
    from data.dir), no "eval" (the scale's default episodes), no "pretrained" (from scratch),
    no "mesh" (MeshConfig(); train.py's resume then takes the flags' mesh), no "budget" (off:
    the run trained its recorded steps).
    Raises KeyError / ValueError naming what is missing."""
    data = raw["data"]
    if "root" in data:
        root, tasks = data["root"], tuple(data["tasks"]) if data.get("tasks") else None
    else:
        root, tasks = _old_data_root(data)
    eval_default = DATA_DEFAULTS.get(raw["scale"], (0, EvalConfig().episodes))[1]
    pre = raw.get("pretrained") or {}
    mesh = raw.get("mesh") or {}
    budget = raw.get("budget") or {}
    for key, entry, cls in (("mesh", mesh, MeshConfig), ("budget", budget, BudgetConfig)):
        unknown = sorted(set(entry) - {f.name for f in dataclasses.fields(cls)})
        if unknown:
            raise ValueError(f"unknown {key} keys: {unknown}")
    return RunConfig(
        scale=raw["scale"],
        model=model_config_from_dict(raw["model"]),
        train=train_config_from_dict(raw["train"]),
        data=DataConfig(
            root=root,
            suite=data["suite"],
            tasks=tasks,
            demos_per_task=data["demos_per_task"],
            dart_noise=data.get("dart_noise", 0.0),
        ),
        eval=EvalConfig(**raw.get("eval", {"episodes": eval_default})),
        pretrained=PretrainedConfig(
            backbone=pre.get("backbone"),
            vision=tuple(pre.get("vision", ())),
            lora_rank=pre.get("lora_rank", 0),
        ),
        mesh=MeshConfig(**mesh),
        budget=BudgetConfig(**budget),
    )
