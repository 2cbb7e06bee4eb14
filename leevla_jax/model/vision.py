"""Vision encoder E_v (SPEC §3, paper §3): patch ViT or small ConvNet towers, fused channel-wise.

From-scratch scales use one small tower (`mini`: a ConvNet whose final feature-map cells are the
patches, docs/MODEL.md). The paper scales fuse DINOv2-L/14 and SigLIP-SO400M/14
as Prismatic/OpenVLA do: both towers see the same 224 px image, their second-to-last-layer patch
features (no final norm, prefix tokens dropped) are concatenated along channels, d0 = 2176.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn

from leevla_jax.config import ConvTowerConfig, VisionConfig, VisionTowerConfig
from leevla_jax.model.layers import GQAttention, flat

_INIT = nn.initializers.normal(stddev=0.02)


def preprocess_images(images):
    """u8[..., H, W, 3] (or float in [0, 1]) -> f32 in [-1, 1]."""
    x = images.astype(jnp.float32)
    if images.dtype == jnp.uint8:
        x = x / 255.0
    return x * 2.0 - 1.0


def check_image_size(images, size: int) -> int:
    """images [B, H, W, 3] must be size x size; -> B."""
    b, h, w, _ = images.shape
    if h != size or w != size:
        raise ValueError(f"images are {h}x{w}, the vision tower expects {size}x{size}")
    return b


class ViTBlock(nn.Module):
    """Pre-LN ViT block with optional LayerScale (DINOv2).   x: [B, S, D]"""

    heads: int
    mlp_dim: int
    layer_scale: bool = False
    gelu_approximate: bool = False
    eps: float = 1e-6

    @nn.compact
    def __call__(self, x):
        d = x.shape[-1]
        scale = lambda name: (
            self.param(name, nn.initializers.constant(1e-5 if d > 256 else 1.0), (d,))
            if self.layer_scale
            else 1.0
        )
        h = nn.LayerNorm(self.eps, name="norm1")(x)
        h = GQAttention(self.heads, self.heads, qkv_bias=True, o_bias=True, name="attn")(
            h, jnp.zeros((1, 1, 1, 1), jnp.float32)
        )
        x = x + scale("ls1") * h
        h = nn.LayerNorm(self.eps, name="norm2")(x)
        h = flat(nn.Dense(self.mlp_dim, kernel_init=_INIT, name="fc1"), h)
        h = nn.gelu(h, approximate=self.gelu_approximate)
        h = flat(nn.Dense(d, kernel_init=_INIT, name="fc2"), h)
        return x + scale("ls2") * h


class MAPHead(nn.Module):
    """SigLIP's multihead attention-pooling head. Not used for patch features: it exists so the
    published tower's parameter count can be reproduced (SPEC §3).   x: [B, S, D] -> [B, D]"""

    heads: int
    mlp_dim: int
    gelu_approximate: bool = True

    @nn.compact
    def __call__(self, x):
        b, _, d = x.shape
        probe = self.param("probe", _INIT, (1, 1, d))
        q = jnp.broadcast_to(probe, (b, 1, d))
        y = nn.MultiHeadDotProductAttention(self.heads, kernel_init=_INIT, name="attn")(q, x)
        h = nn.LayerNorm(1e-6, name="norm")(y)
        h = nn.Dense(self.mlp_dim, kernel_init=_INIT, name="fc1")(h)
        h = nn.Dense(d, kernel_init=_INIT, name="fc2")(
            nn.gelu(h, approximate=self.gelu_approximate)
        )
        return (y + h)[:, 0]


class ViTTower(nn.Module):
    """images f32[B, H, W, 3] in [-1, 1] -> patch features f32[B, N_v, width] (raster order).

    Runs `cfg.used_layers` blocks (Prismatic's second-to-last layer for pretrained towers).
    `published=True` runs every block, the final norm and the MAP head, so `init` creates the
    parameters of the published model (for parameter-count checks only).
    """

    cfg: VisionTowerConfig
    published: bool = False

    @nn.compact
    def __call__(self, images):
        c = self.cfg
        b = check_image_size(images, c.image_size)
        x = nn.Conv(
            c.width,
            (c.patch, c.patch),
            strides=(c.patch, c.patch),
            padding="VALID",
            kernel_init=_INIT,
            name="patch_embed",
        )(images)
        x = x.reshape(b, c.num_patches, c.width)
        x = x + self.param("pos_embed", _INIT, (1, c.num_patches, c.width))
        if c.num_prefix_tokens:
            prefix = self.param("prefix_tokens", _INIT, (1, c.num_prefix_tokens, c.width))
            x = jnp.concatenate([jnp.broadcast_to(prefix, (b,) + prefix.shape[1:]), x], axis=1)
        n_layers = c.layers if self.published else c.used_layers
        for i in range(n_layers):
            x = ViTBlock(
                c.heads, c.mlp_dim, c.layer_scale, c.gelu_approximate, c.ln_eps, name=f"block_{i}"
            )(x)
        if c.final_norm or self.published:
            x = nn.LayerNorm(c.ln_eps, name="final_norm")(x)
        if self.published and c.map_head:
            MAPHead(c.heads, c.mlp_dim, c.gelu_approximate, name="map_head")(x)
        return x[:, c.num_prefix_tokens :]


def spatial_softmax(maps):
    """maps f32[B, H, W, K] -> keypoints f32[B, 2K]: per map, the expected (x, y) in [-1, 1]
    (pixel centres, x along W) under the softmax over its H*W positions (Levine et al. 2016,
    Eq. 2 of "End-to-End Training of Deep Visuomotor Policies"); laid out x_1, y_1, x_2, ..."""
    b, h, w, k = maps.shape
    probs = jax.nn.softmax(maps.reshape(b, h * w, k), axis=1).reshape(b, h, w, k)
    xs = jnp.linspace(-1.0, 1.0, w)
    ys = jnp.linspace(-1.0, 1.0, h)
    ex = jnp.einsum("bhwk,w->bk", probs, xs)
    ey = jnp.einsum("bhwk,h->bk", probs, ys)
    return jnp.stack([ex, ey], axis=-1).reshape(b, 2 * k)


class ConvTower(nn.Module):
    """images f32[B, H, W, 3] in [-1, 1] -> cell features f32[B, grid*grid, width] (raster order).

    stem conv3x3/stem_stride -> per stage conv3x3/2 -> `blocks` x basic residual block -> conv1x1
    to width, each conv followed by GroupNorm + ReLU (not the 1x1), [+ a linear map of the
    spatial-softmax keypoints of stage `keypoint_stage`, broadcast to every cell] + learned position
    embedding -> LayerNorm.
    """

    cfg: ConvTowerConfig

    @nn.compact
    def __call__(self, images):
        c = self.cfg
        b = check_image_size(images, c.image_size)

        def conv_gn(x, ch, stride, name, relu=True):
            x = nn.Conv(
                ch, (3, 3), strides=(stride, stride), padding="SAME", use_bias=False, name=name
            )(x)
            x = nn.GroupNorm(num_groups=c.groups, epsilon=1e-5, name=name + "_gn")(x)
            return nn.relu(x) if relu else x

        x = conv_gn(images, c.stem, c.stem_stride, "stem")
        for i, ch in enumerate(c.channels):
            x = conv_gn(x, ch, 2, f"stage_{i}")
            if c.keypoints and i == c.keypoint_stage:
                keypoints = spatial_softmax(
                    nn.Conv(c.keypoints, (1, 1), kernel_init=_INIT, name="keypoint_maps")(x)
                )
        for i in range(c.blocks):
            y = conv_gn(x, x.shape[-1], 1, f"block_{i}_a")
            x = nn.relu(x + conv_gn(y, x.shape[-1], 1, f"block_{i}_b", relu=False))
        x = nn.Conv(c.width, (1, 1), kernel_init=_INIT, name="out_proj")(x)
        x = x.reshape(b, c.num_patches, c.width)
        if c.keypoints:
            x = x + nn.Dense(c.width, kernel_init=_INIT, name="keypoint_proj")(keypoints)[:, None]
        x = x + self.param("pos_embed", _INIT, (1, c.num_patches, c.width))
        return nn.LayerNorm(1e-6, name="final_norm")(x)


def make_tower(cfg: VisionTowerConfig | ConvTowerConfig, name: str) -> nn.Module:
    return (
        ConvTower(cfg, name=name) if isinstance(cfg, ConvTowerConfig) else ViTTower(cfg, name=name)
    )


class VisionEncoder(nn.Module):
    """E_v: images u8[B, H, W, 3] -> f32[B, N_v, d0], towers concatenated channel-wise."""

    cfg: VisionConfig

    @nn.compact
    def __call__(self, images):
        x = preprocess_images(images)
        feats = [make_tower(t, f"tower_{i}")(x) for i, t in enumerate(self.cfg.towers)]
        return feats[0] if len(feats) == 1 else jnp.concatenate(feats, axis=-1)
