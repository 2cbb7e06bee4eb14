"""The "LLM" backbone (SPEC §3): a Qwen2-style transformer with BIDIRECTIONAL attention, as in
OpenVLA-OFT's parallel decoding. The token embedding table lives here (it embeds the
instruction); no LM head is instantiated since nothing is trained with a language loss.
"""

from __future__ import annotations

import jax.numpy as jnp
import flax.linen as nn

from leevla_jax.config import BackboneConfig
from leevla_jax.model.layers import QwenBlock, RMSNorm, attention_bias, rope_cos_sin


class TokenEmbed(nn.Module):
    """tokens i32[B, M] -> f32[B, M, d] (the language embedding c = Ψ(l) of paper §3)."""

    vocab: int
    width: int

    @nn.compact
    def __call__(self, tokens):
        return nn.Embed(
            self.vocab, self.width, embedding_init=nn.initializers.normal(0.02), name="table"
        )(tokens)


class Backbone(nn.Module):
    """x: f32[B, S, d], key_mask: bool[B, S] (False = padding, never attended to)
    -> final-normed hidden states f32[B, S, d].

    RoPE position of token j = (number of valid tokens before j), so padded language slots take
    no position: the output does not depend on how much padding the instruction got.
    """

    cfg: BackboneConfig

    @nn.compact
    def __call__(self, x, key_mask):
        c = self.cfg
        s = x.shape[1]
        positions = jnp.cumsum(key_mask.astype(jnp.int32), axis=-1) - 1
        rope = rope_cos_sin(jnp.maximum(positions, 0), c.head_dim, c.rope_theta)
        bias = attention_bias(key_mask, causal=False, seq_len=s)
        for i in range(c.layers):
            x = QwenBlock(
                c.heads,
                c.kv_heads,
                c.ffn,
                c.qkv_bias,
                c.rms_eps,
                c.lora_rank,
                c.lora_alpha,
                name=f"layer_{i}",
            )(x, bias, rope)
        return RMSNorm(c.rms_eps, name="final_norm")(x)
