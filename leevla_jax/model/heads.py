"""Small per-token networks (SPEC §3): projector P, proprio token E_s, language grouping, OFT
action head."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn

_INIT = nn.initializers.normal(stddev=0.02)


class Projector(nn.Module):
    """P: patch features f32[..., d0] -> tokens f32[..., d].

    OpenVLA-OFT's fused GELU MLP projector: fc1 d0 -> 4 d0, GELU, fc2 -> d, GELU, fc3 d -> d.
    """

    width: int  # d

    @nn.compact
    def __call__(self, f):
        shape = f.shape
        f = f.reshape(-1, shape[-1])
        x = nn.gelu(nn.Dense(4 * shape[-1], kernel_init=_INIT, name="fc1")(f), approximate=False)
        x = nn.gelu(nn.Dense(self.width, kernel_init=_INIT, name="fc2")(x), approximate=False)
        x = nn.Dense(self.width, kernel_init=_INIT, name="fc3")(x)
        return x.reshape(shape[:-1] + (self.width,))


class ProprioEmbed(nn.Module):
    """E_s: proprio f32[B, 8] -> one token f32[B, d]: Linear(8, d) -> GELU -> Linear(d, d)."""

    width: int

    @nn.compact
    def __call__(self, s):
        x = nn.gelu(nn.Dense(self.width, kernel_init=_INIT, name="fc1")(s), approximate=False)
        return nn.Dense(self.width, kernel_init=_INIT, name="fc2")(x)


class LanguageGrouper(nn.Module):
    """g consecutive instruction-token embeddings -> one backbone token (ModelConfig.lang_group).

    x: f32[B, M, d], mask: bool[B, M] -> (f32[B, ceil(M/g), d], bool[B, ceil(M/g)]): padded slots
    are zeroed before the concat, a group is valid when any of its tokens is.
    """

    group: int

    @nn.compact
    def __call__(self, x, mask):
        b, m, d = x.shape
        pad = -m % self.group
        x = jnp.pad(x * mask[..., None], ((0, 0), (0, pad), (0, 0)))
        mask = jnp.pad(mask, ((0, 0), (0, pad)))
        x = x.reshape(b * (m + pad) // self.group, self.group * d)
        x = nn.Dense(d, kernel_init=_INIT, name="fc")(x)
        return x.reshape(b, -1, d), mask.reshape(b, -1, self.group).any(-1)


class ActionHead(nn.Module):
    """OFT parallel continuous action predictor (an MLPResNet).

    h: f32[B, T*K, d] (final hidden states of the action tokens, time-major; K tokens per chunk
    step, K = F in OFT) -> a: f32[B, T, F].
    reshape (T, K*d) -> LN -> Linear(K*d, d) -> ReLU -> blocks x [x + ReLU(Linear(LN(x)))]
    -> LN -> Linear(d, F).
    """

    chunk: int  # T
    action_dim: int  # F
    blocks: int = 2
    tokens_per_step: int | None = None  # K; None = F

    @nn.compact
    def __call__(self, h):
        b, tk, d = h.shape
        k = self.action_dim if self.tokens_per_step is None else self.tokens_per_step
        if tk != self.chunk * k:
            raise ValueError(f"expected {self.chunk * k} action tokens, got {tk}")
        x = h.reshape(b * self.chunk, k * d)  # 2-D matmuls (see layers.flat)
        x = nn.LayerNorm(1e-5, name="norm_in")(x)
        x = jax.nn.relu(nn.Dense(d, kernel_init=_INIT, name="fc_in")(x))
        for i in range(self.blocks):
            y = nn.LayerNorm(1e-5, name=f"block_{i}_norm")(x)
            x = x + jax.nn.relu(nn.Dense(d, kernel_init=_INIT, name=f"block_{i}_fc")(y))
        x = nn.LayerNorm(1e-5, name="norm_out")(x)
        x = nn.Dense(self.action_dim, kernel_init=_INIT, name="fc_out")(x)
        return x.reshape(b, self.chunk, self.action_dim)
