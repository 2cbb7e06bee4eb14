"""Future Feature Decoder D (training only; SPEC §3, paper §3 "D: R^d -> R^d0").

Input sequence (length T*F + N):
    [action-token hidden states (T*F) ; vision-token hidden states gathered in P2P order (N)]
    + learned rank embeddings (one per sequence position).
A few CAUSAL Qwen2-style blocks, final RMSNorm, Linear d -> d0 at the vision positions. The
prediction at rank r therefore sees every action token and the vision tokens of ranks <= r:
in P2P order each token is predicted after its cluster's prototypes. Predictions are scattered
back to raster order (pred[perm[r]] = out[r]) before the losses.
"""

from __future__ import annotations

import jax.numpy as jnp
import flax.linen as nn

from leevla_jax.config import DecoderConfig
from leevla_jax.model.layers import QwenBlock, RMSNorm, attention_bias, flat

_INIT = nn.initializers.normal(stddev=0.02)


def gather_tokens(x, perm):
    """x: [B, N, D], perm: i32[B, N] -> x[b, perm[b, r]] : [B, N, D]."""
    return jnp.take_along_axis(x, perm[..., None], axis=1)


def scatter_back(y, perm):
    """Inverse of `gather_tokens`: y[B, N, D] in rank order -> raster order, out[b, perm[b,r]] =
    y[b, r]. Implemented as a gather with the inverse permutation."""
    inv = jnp.argsort(perm, axis=-1)
    return jnp.take_along_axis(y, inv[..., None], axis=1)


class FutureFeatureDecoder(nn.Module):
    """action_h: f32[B, T*F, d], vision_h: f32[B, N, d] (raster), perm: i32[B, N]
    -> predicted t+T features f32[B, N, d0] in RASTER order."""

    cfg: DecoderConfig
    d0: int
    rms_eps: float = 1e-6

    @nn.compact
    def __call__(self, action_h, vision_h, perm):
        c = self.cfg
        ta, n = action_h.shape[1], vision_h.shape[1]
        d = vision_h.shape[-1]
        x = jnp.concatenate([action_h, gather_tokens(vision_h, perm)], axis=1)
        x = x + self.param("rank_embed", _INIT, (1, ta + n, d))
        bias = attention_bias(None, causal=True, seq_len=ta + n)
        for i in range(c.layers):
            x = QwenBlock(c.heads, c.kv_heads, c.ffn, True, self.rms_eps, name=f"layer_{i}")(
                x, bias, None
            )
        x = RMSNorm(self.rms_eps, name="final_norm")(x[:, ta:])
        pred = flat(nn.Dense(self.d0, kernel_init=_INIT, name="out_proj"), x)
        return scatter_back(pred, perm)
