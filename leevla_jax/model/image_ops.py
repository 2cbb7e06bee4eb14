"""Jittable image operations shared by training augmentation and inference (OpenVLA-OFT recipe).

OFT trains with a random crop of 0.9 of the area (aspect 1) resized back, plus colour jitter, and
evaluates on the deterministic CENTER crop of the same area. Images here are f32[H, W, 3] in
[0, 1] (one image; vmap for batches).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def to_float(images):
    """u8 -> f32 in [0, 1]; float input is passed through."""
    return images.astype(jnp.float32) / 255.0 if images.dtype == jnp.uint8 else images


def _interp_matrix(n: int, start, side):
    """Bilinear resampling matrix W f32[n, n]: output pixel i reads source coordinate
    y_i = start * n + (i + 0.5) * side - 0.5 (pixel centres), W[i, j] = max(0, 1 - |y_i - j|)
    with y clamped to the image (edge pixels repeat)."""
    y = start * n + (jnp.arange(n, dtype=jnp.float32) + 0.5) * side - 0.5
    y = jnp.clip(y, 0.0, n - 1.0)
    return jax.nn.relu(1.0 - jnp.abs(y[:, None] - jnp.arange(n, dtype=jnp.float32)[None, :]))


def crop_resize(image, area: float, offset):
    """Crop a square window of `area` (fraction of the image area) whose top-left corner is at
    `offset` f32[2] (fraction of (H, W), in [0, 1 - sqrt(area)]) and resize it back to H x W
    with bilinear interpolation (two small matmuls: cheap to compile and to run).
    image: f32[H, W, C] -> f32[H, W, C]"""
    h, w = image.shape[:2]
    side = jnp.sqrt(jnp.float32(area))
    offset = jnp.asarray(offset, jnp.float32)
    wy = _interp_matrix(h, offset[0], side)
    wx = _interp_matrix(w, offset[1], side)
    return jnp.einsum("ih,hwc,jw->ijc", wy, image, wx)


def shift(image, pad: int, offset):
    """DrQ's random shift (Kostrikov et al. 2020): edge-pad by `pad` pixels and crop H x W back
    with its top-left corner at the integer `offset` i32[2] in [0, 2 * pad].
    image: f32[H, W, C] -> f32[H, W, C]"""
    h, w, c = image.shape
    padded = jnp.pad(image, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    return jax.lax.dynamic_slice(padded, (offset[0], offset[1], 0), (h, w, c))


def center_crop_resize(image, area: float):
    side = jnp.sqrt(jnp.float32(area))
    return crop_resize(image, area, jnp.full((2,), (1.0 - side) / 2.0))


def adjust_brightness(image, delta):
    return image + delta


def adjust_contrast(image, factor):
    mean = jnp.mean(image, axis=(0, 1), keepdims=True)
    return (image - mean) * factor + mean


def _gray(image):
    return jnp.sum(image * jnp.array([0.299, 0.587, 0.114], jnp.float32), -1, keepdims=True)


def adjust_saturation(image, factor):
    g = _gray(image)
    return (image - g) * factor + g


# numpy, not jnp: a jnp constant at import would start JAX's backend before train.py can set
# its CPU device count (MeshConfig.cpu_devices).
_RGB2YIQ = np.array(
    [[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]], np.float32
)


def adjust_hue(image, delta):
    """Rotate the chroma plane by 2π·delta (delta in turns, like tf.image.adjust_hue's range)."""
    yiq = image @ _RGB2YIQ.T
    a = 2.0 * jnp.pi * delta
    c, s = jnp.cos(a), jnp.sin(a)
    i, q = yiq[..., 1] * c - yiq[..., 2] * s, yiq[..., 1] * s + yiq[..., 2] * c
    yiq = jnp.stack([yiq[..., 0], i, q], -1)
    return yiq @ jnp.linalg.inv(_RGB2YIQ).T
