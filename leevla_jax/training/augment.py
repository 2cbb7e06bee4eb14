"""OFT-style image augmentation inside the jitted train step (SPEC §6).

Per sample and per view one set of parameters is drawn (the crop position, or DrQ's integer
shift with `shift_pixels`; brightness, contrast, saturation, hue) and applied to BOTH frames t
and t+T of that view, so patch i of frame t and patch i of frame t+T still cover the same image
region (DPP's θ compares them patch by patch).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from leevla_jax.config import TrainConfig
from leevla_jax.model import image_ops


def _augment_pair(img_t, img_tT, key, cfg: TrainConfig):
    """img_*: f32[H, W, 3] in [0, 1] -> both augmented with the same parameters."""
    k = jax.random.split(key, 5)
    if cfg.shift_pixels > 0:
        pad = cfg.shift_pixels
        offset = jax.random.randint(k[0], (2,), 0, 2 * pad + 1)
        crop = lambda img: image_ops.shift(img, pad, offset)
    else:
        side = jnp.sqrt(jnp.float32(cfg.crop_area))
        offset = jax.random.uniform(k[0], (2,), minval=0.0, maxval=1.0 - side)
        crop = lambda img: image_ops.crop_resize(img, cfg.crop_area, offset)
    bright = jax.random.uniform(k[1], (), minval=-cfg.brightness, maxval=cfg.brightness)
    contrast = jax.random.uniform(k[2], (), minval=1 - cfg.contrast, maxval=1 + cfg.contrast)
    sat = jax.random.uniform(k[3], (), minval=1 - cfg.saturation, maxval=1 + cfg.saturation)
    hue = jax.random.uniform(k[4], (), minval=-cfg.hue, maxval=cfg.hue)

    def one(img):
        x = crop(img)
        x = image_ops.adjust_brightness(x, bright)
        x = image_ops.adjust_contrast(x, contrast)
        x = image_ops.adjust_saturation(x, sat)
        x = image_ops.adjust_hue(x, hue)
        return jnp.clip(x, 0.0, 1.0)

    return one(img_t), one(img_tT)


def augment_batch(batch, key, cfg: TrainConfig):
    """-> dict of f32[B, H, W, 3] in [0, 1]: agentview/wrist at t and t+T (augmented when
    cfg.augment; otherwise just converted to float)."""
    names = ("agentview_rgb", "eye_in_hand_rgb")
    out = {}
    keys = jax.random.split(key, len(names))
    for name, k in zip(names, keys):
        img_t = image_ops.to_float(batch[name])
        img_tT = image_ops.to_float(batch["future_" + name])
        if cfg.augment:
            ks = jax.random.split(k, img_t.shape[0])
            img_t, img_tT = jax.vmap(lambda a, b, kk: _augment_pair(a, b, kk, cfg))(
                img_t, img_tT, ks
            )
        out[name], out["future_" + name] = img_t, img_tT
    return out
