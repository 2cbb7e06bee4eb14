"""Small per-token networks (SPEC §3): projector P, proprio token E_s, OFT action head."""

from __future__ import annotations

import jax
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


class ActionHead(nn.Module):
    """OFT parallel continuous action predictor (an MLPResNet).

    h: f32[B, T*F, d] (final hidden states of the action tokens, time-major) -> a: f32[B, T, F].
    reshape (T, F*d) -> LN -> Linear(F*d, d) -> ReLU -> blocks x [x + ReLU(Linear(LN(x)))]
    -> LN -> Linear(d, F).
    """

    chunk: int       # T
    action_dim: int  # F
    blocks: int = 2

    @nn.compact
    def __call__(self, h):
        b, tf, d = h.shape
        if tf != self.chunk * self.action_dim:
            raise ValueError(f"expected {self.chunk * self.action_dim} action tokens, got {tf}")
        x = h.reshape(b * self.chunk, self.action_dim * d)  # 2-D matmuls (see layers.flat)
        x = nn.LayerNorm(1e-5, name="norm_in")(x)
        x = jax.nn.relu(nn.Dense(d, kernel_init=_INIT, name="fc_in")(x))
        for i in range(self.blocks):
            y = nn.LayerNorm(1e-5, name=f"block_{i}_norm")(x)
            x = x + jax.nn.relu(nn.Dense(d, kernel_init=_INIT, name=f"block_{i}_fc")(y))
        x = nn.LayerNorm(1e-5, name="norm_out")(x)
        x = nn.Dense(self.action_dim, kernel_init=_INIT, name="fc_out")(x)
        return x.reshape(b, self.chunk, self.action_dim)
