"""The LEEVLA model (SPEC §3, paper §3 and Fig. 1) as one Flax linen module with one method per
stage, so training and inference call exactly the stages they need.

Parameter tree (top-level keys of params):
    vision        E_v (shared by both views; the EMA target encoder is a copy of this subtree)
    projector     P
    embed         language embedding table
    lang_proj     language grouping, g token embeddings -> one backbone token (cfg.lang_group > 1)
    proprio       E_s
    backbone      Qwen2-style bidirectional transformer
    action_head   OFT MLPResNet head
    decoder       Future Feature Decoder D (training only)

Backbone sequence: [vision N ; proprio 1 ; language M (padded, masked; M/g groups when
cfg.lang_group = g > 1) ; T*K zero action tokens (K = F in OFT, cfg.tokens_per_step)],
N = 2 * N_v with the third-person view first, then the wrist view.
"""

from __future__ import annotations

import jax.numpy as jnp
import flax.linen as nn

from leevla_jax.config import ModelConfig
from leevla_jax.model.backbone import Backbone, TokenEmbed
from leevla_jax.model.decoder import FutureFeatureDecoder
from leevla_jax.model.heads import ActionHead, LanguageGrouper, ProprioEmbed, Projector
from leevla_jax.model.vision import VisionEncoder


class LEEVLA(nn.Module):
    cfg: ModelConfig

    def setup(self):
        c = self.cfg
        d = c.backbone.hidden
        self.vision = VisionEncoder(c.vision)
        self.projector = Projector(d)
        self.embed = TokenEmbed(c.backbone.vocab, d)
        self.proprio = ProprioEmbed(d)
        self.backbone = Backbone(c.backbone)
        self.action_head = ActionHead(c.chunk, c.action_dim, c.head_blocks, c.tokens_per_step)
        if c.lang_group > 1:
            self.lang_proj = LanguageGrouper(c.lang_group)
        self.decoder = FutureFeatureDecoder(c.decoder, c.vision.d0, c.backbone.rms_eps)

    # ---- stages ------------------------------------------------------------------------------

    def encode(self, agentview, wrist):
        """E_v on both views: u8[B, H, W, 3] x 2 -> f32[B, N, d0] (third-person first)."""
        b = agentview.shape[0]
        f = self.vision(jnp.concatenate([agentview, wrist], axis=0))  # [2B, N_v, d0]
        return jnp.concatenate([f[:b], f[b:]], axis=1)

    def project(self, f):
        """P: f32[B, N, d0] -> f32[B, N, d]."""
        return self.projector(f)

    def embed_tokens(self, tokens):
        """tokens i32[B, M] -> f32[B, M, d]."""
        return self.embed(tokens)

    def forward(self, f, proprio, tokens, token_mask):
        """Backbone + action head from patch features f: f32[B, N, d0].

        Returns dict: actions f32[B, T, F], action_hidden f32[B, T*F, d],
        vision_hidden f32[B, N, d] (final hidden states, used by the decoder).
        """
        c = self.cfg
        b, n, _ = f.shape
        if n != c.num_vision_tokens:
            raise ValueError(f"expected {c.num_vision_tokens} vision tokens, got {n}")
        if tokens.ndim != 2 or token_mask.shape != tokens.shape:
            raise ValueError(
                f"tokens {tokens.shape} and token_mask {token_mask.shape} must both be [B, M]"
            )
        x_v = self.project(f)
        x_s = self.proprio(proprio.astype(jnp.float32))[:, None]
        x_l, l_mask = self.embed_tokens(tokens), token_mask.astype(bool)
        if c.lang_group > 1:
            x_l, l_mask = self.lang_proj(x_l, l_mask)
        d = x_v.shape[-1]
        ta = c.num_action_tokens
        x_a = jnp.zeros((b, ta, d), x_v.dtype)  # "empty" action-token embeddings (OFT)
        x = jnp.concatenate([x_v, x_s, x_l, x_a], axis=1)
        ones = lambda k: jnp.ones((b, k), bool)
        key_mask = jnp.concatenate([ones(n + 1), l_mask, ones(ta)], axis=1)
        h = self.backbone(x, key_mask)
        action_h = h[:, -ta:]
        return {
            "actions": self.action_head(action_h),
            "action_hidden": action_h,
            "vision_hidden": h[:, :n],
        }

    def predict_future(self, action_hidden, vision_hidden, perm):
        """D: -> predicted frame t+T features f32[B, N, d0] in raster order."""
        return self.decoder(action_hidden, vision_hidden, perm)

    # ---- entry points ------------------------------------------------------------------------

    def __call__(self, agentview, wrist, proprio, tokens, token_mask):
        """Inference: E_v, P, backbone and action head only -> actions f32[B, T, F]."""
        return self.forward(self.encode(agentview, wrist), proprio, tokens, token_mask)["actions"]

    def init_all(self, agentview, wrist, proprio, tokens, token_mask):
        """Touches every stage (decoder included) so `init` creates all parameters."""
        out = self.forward(self.encode(agentview, wrist), proprio, tokens, token_mask)
        perm = jnp.broadcast_to(
            jnp.arange(self.cfg.num_vision_tokens), out["vision_hidden"].shape[:2]
        )
        return out["actions"], self.predict_future(out["action_hidden"], out["vision_hidden"], perm)
