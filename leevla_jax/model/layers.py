"""Transformer building blocks in the Qwen2 / Llama style (SPEC §3).

RMSNorm, rotary position embeddings (HF "rotate_half" layout), grouped-query attention with
optional q/k/v biases and an additive key mask, SwiGLU MLP, and the pre-norm block.
All computations in float32.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn

from leevla_jax.model import lora

_DENSE_INIT = nn.initializers.normal(stddev=0.02)
_NEG_INF = -1e30  # finite: a fully masked row gives a uniform softmax, never NaN


def flat(layer, x):
    """Apply a per-token layer to x[..., D] as one 2-D matmul on [prod(...), D]: XLA:CPU's
    backward of a Dense on [B, S, D] was ~2x slower than on the flattened input (measured)."""
    y = layer(x.reshape(-1, x.shape[-1]))
    return y.reshape(x.shape[:-1] + y.shape[-1:])


class RMSNorm(nn.Module):
    """y = x / sqrt(mean(x^2) + eps) * w.   x: [..., D]"""

    eps: float = 1e-6

    @nn.compact
    def __call__(self, x):
        w = self.param("scale", nn.initializers.ones, (x.shape[-1],))
        x32 = x.astype(jnp.float32)
        y = x32 * jax.lax.rsqrt(jnp.mean(x32 * x32, axis=-1, keepdims=True) + self.eps)
        return (y * w).astype(x.dtype)


def rope_cos_sin(positions, head_dim: int, theta: float):
    """positions: i32[..., S] -> (cos, sin) f32[..., S, head_dim], frequencies repeated twice
    (HF layout: pair (i, i + head_dim/2) rotates by position * theta^(-2i/head_dim))."""
    inv_freq = 1.0 / (theta ** (jnp.arange(0, head_dim, 2, dtype=jnp.float32) / head_dim))
    freqs = positions.astype(jnp.float32)[..., None] * inv_freq
    emb = jnp.concatenate([freqs, freqs], axis=-1)
    return jnp.cos(emb), jnp.sin(emb)


def apply_rope(x, cos, sin):
    """x: [B, S, H, Dh]; cos/sin: [S, Dh] or [B, S, Dh]."""
    if cos.ndim == 2:
        cos, sin = cos[None], sin[None]
    cos, sin = cos[:, :, None, :], sin[:, :, None, :]
    half = x.shape[-1] // 2
    x1, x2 = x[..., :half], x[..., half:]
    rotated = jnp.concatenate([-x2, x1], axis=-1)
    return x * cos + rotated * sin


def attention_bias(key_mask, causal: bool, seq_len: int):
    """Additive attention bias [B or 1, 1, S, S] from key_mask bool[B, S] (True = attend) and
    an optional causal constraint (query i sees keys j <= i)."""
    bias = jnp.zeros((1, 1, seq_len, seq_len), jnp.float32)
    if key_mask is not None:
        bias = bias + jnp.where(key_mask[:, None, None, :], 0.0, _NEG_INF)
    if causal:
        tri = jnp.tril(jnp.ones((seq_len, seq_len), bool))
        bias = bias + jnp.where(tri, 0.0, _NEG_INF)[None, None]
    return bias


class GQAttention(nn.Module):
    """Grouped-query self-attention: `heads` query heads share `kv_heads` key/value heads.

    x: [B, S, D], bias: [B|1, 1, S, S] additive, rope: (cos, sin) [S, Dh] or None -> [B, S, D].
    """

    heads: int
    kv_heads: int
    qkv_bias: bool = True
    o_bias: bool = False  # ViT towers have an output-projection bias, Qwen/Llama do not
    lora_rank: int = 0  # > 0: LoRA adapters on q/k/v/o (model/lora.py)
    lora_alpha: float = 16.0

    @nn.compact
    def __call__(self, x, bias, rope=None):
        b, s, d = x.shape
        if d % self.heads or self.heads % self.kv_heads:
            raise ValueError(f"width {d} / heads {self.heads} / kv_heads {self.kv_heads} mismatch")
        dh = d // self.heads
        dense = lambda n, name, bias_: lora.dense(
            n,
            use_bias=bias_,
            kernel_init=_DENSE_INIT,
            name=name,
            lora_rank=self.lora_rank,
            lora_alpha=self.lora_alpha,
        )
        q = flat(dense(self.heads * dh, "q_proj", self.qkv_bias), x).reshape(b, s, self.heads, dh)
        k = flat(dense(self.kv_heads * dh, "k_proj", self.qkv_bias), x).reshape(
            b, s, self.kv_heads, dh
        )
        v = flat(dense(self.kv_heads * dh, "v_proj", self.qkv_bias), x).reshape(
            b, s, self.kv_heads, dh
        )
        if rope is not None:
            q, k = apply_rope(q, *rope), apply_rope(k, *rope)
        g = self.heads // self.kv_heads
        # Query head h uses kv head h // g (HF repeat_kv layout). Heads-major [B, H, S, Dh] and
        # plain batched matmuls: ~2-3x faster on XLA:CPU than a 5-D grouped einsum (measured).
        q = q.transpose(0, 2, 1, 3)
        k = jnp.repeat(k, g, axis=2).transpose(0, 2, 1, 3)
        v = jnp.repeat(v, g, axis=2).transpose(0, 2, 1, 3)
        logits = jnp.matmul(q, k.swapaxes(-1, -2)) / jnp.sqrt(jnp.float32(dh))
        probs = jax.nn.softmax(logits + bias, axis=-1)  # bias [B|1, 1, S, S]
        out = jnp.matmul(probs, v).transpose(0, 2, 1, 3).reshape(b, s, self.heads * dh)
        return flat(dense(d, "o_proj", self.o_bias), out)


class SwiGLU(nn.Module):
    """down(silu(gate(x)) * up(x)).   x: [..., D] -> [..., D]"""

    ffn: int
    lora_rank: int = 0  # > 0: LoRA adapters on gate/up/down (model/lora.py)
    lora_alpha: float = 16.0

    @nn.compact
    def __call__(self, x):
        shape = x.shape
        x = x.reshape(-1, shape[-1])
        dense = lambda n, name: lora.dense(
            n,
            use_bias=False,
            kernel_init=_DENSE_INIT,
            name=name,
            lora_rank=self.lora_rank,
            lora_alpha=self.lora_alpha,
        )
        gate = dense(self.ffn, "gate_proj")(x)
        up = dense(self.ffn, "up_proj")(x)
        y = dense(shape[-1], "down_proj")(jax.nn.silu(gate) * up)
        return y.reshape(shape)


class QwenBlock(nn.Module):
    """Pre-norm block: x + Attn(RMSNorm(x)); x + SwiGLU(RMSNorm(x)).   x: [B, S, D]"""

    heads: int
    kv_heads: int
    ffn: int
    qkv_bias: bool = True
    eps: float = 1e-6
    lora_rank: int = 0
    lora_alpha: float = 16.0

    @nn.compact
    def __call__(self, x, bias, rope=None):
        h = RMSNorm(self.eps, name="input_norm")(x)
        x = x + GQAttention(
            self.heads,
            self.kv_heads,
            self.qkv_bias,
            lora_rank=self.lora_rank,
            lora_alpha=self.lora_alpha,
            name="attn",
        )(h, bias, rope)
        h = RMSNorm(self.eps, name="post_attn_norm")(x)
        return x + SwiGLU(self.ffn, self.lora_rank, self.lora_alpha, name="mlp")(h)
