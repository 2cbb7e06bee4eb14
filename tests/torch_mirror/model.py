"""PyTorch mirror of the LEEVLA model (SPEC §3), functional over the exported parameter dict
(docs/parity.md: keys are Flax paths joined by ".", Flax layouts, so a Dense kernel is [in, out]
and is used as `x @ kernel`; a torch nn.Linear would hold `kernel.T`).

`build_model(params, config)` returns an object with one method per golden item:
vision_encoder, projector, proprio_embed, token_embed, language_tokens, backbone_block, backbone,
action_head, future_decoder, policy, training_losses. Written from SPEC §3, the config docs and
docs/parity.md. Vision towers are patch ViTs or small ConvNets (tower config "kind": "conv");
`lang_group` g > 1 concatenates g token embeddings into one backbone token (lang_proj.fc);
`action_tokens_per_step` K (absent = F) sets the T·K action tokens the head reads.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from . import losses as L


def _linear(p, prefix, x):
    y = x @ p[prefix + ".kernel"]
    b = p.get(prefix + ".bias")
    return y if b is None else y + b


def _layer_norm(p, prefix, x, eps):
    return F.layer_norm(x, x.shape[-1:], p[prefix + ".scale"], p[prefix + ".bias"], eps)


def _rms_norm(p, prefix, x, eps):
    return x * torch.rsqrt(x.pow(2).mean(-1, keepdim=True) + eps) * p[prefix + ".scale"]


def _rotate_half(x):
    h = x.shape[-1] // 2
    return torch.cat([-x[..., h:], x[..., :h]], dim=-1)


def _rope(positions, head_dim, theta):
    """positions [B, S] -> cos, sin [B, S, head_dim] (HF layout: halves share frequencies)."""
    inv = 1.0 / (theta ** (torch.arange(0, head_dim, 2, dtype=torch.float32) / head_dim))
    ang = positions.to(torch.float32)[..., None] * inv
    ang = torch.cat([ang, ang], dim=-1)
    return ang.cos(), ang.sin()


def _attention(p, prefix, x, heads, kv_heads, allowed=None, rope=None):
    """Grouped-query attention; allowed: bool [B|1, S, S] (query, key) or None (all)."""
    b, s, d = x.shape
    dh = d // heads
    q = _linear(p, prefix + ".q_proj", x).view(b, s, heads, dh).transpose(1, 2)
    k = _linear(p, prefix + ".k_proj", x).view(b, s, kv_heads, dh).transpose(1, 2)
    v = _linear(p, prefix + ".v_proj", x).view(b, s, kv_heads, dh).transpose(1, 2)
    if rope is not None:
        cos, sin = rope[0][:, None], rope[1][:, None]
        q = q * cos + _rotate_half(q) * sin
        k = k * cos + _rotate_half(k) * sin
    rep = heads // kv_heads  # query head h reads kv head h // rep
    k = k.repeat_interleave(rep, dim=1)
    v = v.repeat_interleave(rep, dim=1)
    scores = (q @ k.transpose(-1, -2)) / math.sqrt(dh)
    if allowed is not None:
        scores = scores.masked_fill(~allowed[:, None], float("-inf"))
    out = scores.softmax(-1) @ v
    return _linear(p, prefix + ".o_proj", out.transpose(1, 2).reshape(b, s, d))


def _qwen_block(p, prefix, x, heads, kv_heads, eps, allowed, rope):
    x = x + _attention(
        p,
        prefix + ".attn",
        _rms_norm(p, prefix + ".input_norm", x, eps),
        heads,
        kv_heads,
        allowed,
        rope,
    )
    h = _rms_norm(p, prefix + ".post_attn_norm", x, eps)
    mlp = prefix + ".mlp"
    gated = F.silu(_linear(p, mlp + ".gate_proj", h)) * _linear(p, mlp + ".up_proj", h)
    return x + _linear(p, mlp + ".down_proj", gated)


def _same_pad(size, k, stride):
    """(before, after) padding of a "SAME" conv (XLA/TF rule): out = ceil(size / stride), the
    odd pixel of the total pad goes after; unlike torch's symmetric padding=1 for stride 2."""
    out = -(-size // stride)
    total = max((out - 1) * stride + k - size, 0)
    return total // 2, total - total // 2


def _conv_same(x, kernel, stride, bias=None):
    """x [B, C, H, W]; kernel HWIO (Flax) -> a torch conv with SAME padding."""
    kh, kw = kernel.shape[:2]
    ph, pw = _same_pad(x.shape[2], kh, stride), _same_pad(x.shape[3], kw, stride)
    x = F.pad(x, (pw[0], pw[1], ph[0], ph[1]))
    return F.conv2d(x, kernel.permute(3, 2, 0, 1), bias, stride=stride)


def _spatial_softmax(maps):
    """maps [B, K, H, W] -> [B, 2K]: each map's softmax-weighted mean pixel position, x (along
    W) then y, on a [-1, 1] grid of pixel centres."""
    b, k, h, w = maps.shape
    probs = torch.softmax(maps.flatten(2), dim=-1)  # [B, K, H*W]
    gy, gx = torch.meshgrid(torch.linspace(-1, 1, h), torch.linspace(-1, 1, w), indexing="ij")
    ex = (probs * gx.reshape(-1)).sum(-1)
    ey = (probs * gy.reshape(-1)).sum(-1)
    return torch.stack([ex, ey], dim=-1).reshape(b, 2 * k)


class MirrorLEEVLA:
    def __init__(self, params, config):
        self.p = {k: v.float() if v.is_floating_point() else v for k, v in params.items()}
        self.cfg = config
        self.bb = config["backbone"]
        self.d = self.bb["hidden"]
        self.T, self.F = config["chunk"], config["action_dim"]
        self.K = config.get("action_tokens_per_step") or self.F  # action tokens per chunk step
        self.g = config.get("lang_group", 1)

    # ---- vision --------------------------------------------------------------------------

    def _tower(self, prefix, t, images):
        """images f32 [B, H, W, 3] in [-1, 1] -> [B, N_v, width]."""
        p = self.p
        w = p[prefix + ".patch_embed.kernel"].permute(3, 2, 0, 1)  # HWIO -> OIHW
        x = F.conv2d(
            images.permute(0, 3, 1, 2), w, p[prefix + ".patch_embed.bias"], stride=t["patch"]
        )
        x = x.flatten(2).transpose(1, 2)  # raster order of the patch grid
        x = x + p[prefix + ".pos_embed"]
        npre = t["num_prefix_tokens"]
        if npre:
            x = torch.cat([p[prefix + ".prefix_tokens"].expand(x.shape[0], -1, -1), x], dim=1)
        n_layers = t["layers"] if t["feature_layers"] is None else t["feature_layers"]
        eps = t["ln_eps"]
        gelu = "tanh" if t["gelu_approximate"] else "none"
        for i in range(n_layers):
            blk = f"{prefix}.block_{i}"
            ls = (lambda n: p[f"{blk}.{n}"]) if t["layer_scale"] else (lambda n: 1.0)
            x = x + ls("ls1") * _attention(
                p, blk + ".attn", _layer_norm(p, blk + ".norm1", x, eps), t["heads"], t["heads"]
            )
            h = F.gelu(
                _linear(p, blk + ".fc1", _layer_norm(p, blk + ".norm2", x, eps)), approximate=gelu
            )
            x = x + ls("ls2") * _linear(p, blk + ".fc2", h)
        if t["final_norm"]:
            x = _layer_norm(p, prefix + ".final_norm", x, eps)
        return x[:, npre:]

    def _conv_tower(self, prefix, t, images):
        """ConvNet tower: images f32 [B, H, W, 3] in [-1, 1] -> [B, grid², width] (raster order
        of the final feature map). Each 3x3 conv (no bias) -> GroupNorm(groups, eps 1e-5) ->
        ReLU; a basic residual block's second norm feeds ReLU(x + ·); then a 1x1 conv with bias,
        + pos_embed, LayerNorm (eps 1e-6)."""
        p, groups = self.p, t["groups"]

        def conv_gn(x, name, stride, relu=True):
            x = _conv_same(x, p[f"{prefix}.{name}.kernel"], stride)
            x = F.group_norm(
                x, groups, p[f"{prefix}.{name}_gn.scale"], p[f"{prefix}.{name}_gn.bias"], 1e-5
            )
            return F.relu(x) if relu else x

        n_kp, kp_stage = t.get("keypoints", 0), t.get("keypoint_stage", 1)
        x = conv_gn(images.permute(0, 3, 1, 2), "stem", t.get("stem_stride", 1))
        for i in range(len(t["channels"])):
            x = conv_gn(x, f"stage_{i}", 2)
            if n_kp and i == kp_stage:
                maps = _conv_same(
                    x, p[prefix + ".keypoint_maps.kernel"], 1, p[prefix + ".keypoint_maps.bias"]
                )
                keypoints = _spatial_softmax(maps)
        for i in range(t["blocks"]):
            y = conv_gn(x, f"block_{i}_a", 1)
            x = F.relu(x + conv_gn(y, f"block_{i}_b", 1, relu=False))
        x = _conv_same(x, p[prefix + ".out_proj.kernel"], 1, p[prefix + ".out_proj.bias"])
        x = x.flatten(2).transpose(1, 2)
        if n_kp:
            x = x + _linear(p, prefix + ".keypoint_proj", keypoints)[:, None]
        x = x + p[prefix + ".pos_embed"]
        return _layer_norm(p, prefix + ".final_norm", x, 1e-6)

    def _encode_view(self, images, prefix="vision"):
        x = images.to(torch.float32)
        if images.dtype == torch.uint8:
            x = x / 255.0
        x = x * 2.0 - 1.0
        towers = self.cfg["vision"]["towers"]
        return torch.cat(
            [
                (self._conv_tower if t.get("kind") == "conv" else self._tower)(
                    f"{prefix}.tower_{i}", t, x
                )
                for i, t in enumerate(towers)
            ],
            dim=-1,
        )

    def vision_encoder(self, agentview, wrist, prefix="vision"):
        """-> [B, 2·N_v, d0], third-person view first."""
        return torch.cat(
            [self._encode_view(agentview, prefix), self._encode_view(wrist, prefix)], dim=1
        )

    # ---- tokens ----------------------------------------------------------------------------

    def projector(self, f):
        p = self.p
        x = F.gelu(_linear(p, "projector.fc1", f))
        x = F.gelu(_linear(p, "projector.fc2", x))
        return _linear(p, "projector.fc3", x)

    def proprio_embed(self, s):
        return _linear(self.p, "proprio.fc2", F.gelu(_linear(self.p, "proprio.fc1", s.float())))

    def token_embed(self, tokens):
        return self.p["embed.table.embedding"][tokens.long()]

    def language_tokens(self, tokens, token_mask):
        """The backbone's language slots: embeddings [B, M, d] and mask, or with lang_group g > 1
        groups of g consecutive embeddings (padded slots zeroed, M padded to a multiple of g)
        concatenated and projected by lang_proj.fc -> {"out": [B, ceil(M/g), d], "mask": a
        group is valid when any of its tokens is}."""
        x, mask = self.token_embed(tokens), token_mask.bool()
        g = self.g
        if g > 1:
            b, m, d = x.shape
            pad = -m % g
            x = F.pad(x * mask[..., None], (0, 0, 0, pad)).reshape(b, (m + pad) // g, g * d)
            x = _linear(self.p, "lang_proj.fc", x)
            mask = F.pad(mask, (0, pad)).reshape(b, -1, g).any(-1)
        return {"out": x, "mask": mask}

    # ---- backbone --------------------------------------------------------------------------

    def _backbone_context(self, key_mask):
        key_mask = key_mask.bool()
        # RoPE position = number of valid tokens before this one (padding takes no position)
        positions = (key_mask.long().cumsum(-1) - 1).clamp_min(0)
        rope = _rope(positions, self.d // self.bb["heads"], self.bb["rope_theta"])
        allowed = key_mask[:, None, :].expand(-1, key_mask.shape[1], -1)  # bidirectional
        return allowed, rope

    def backbone_block(self, x, key_mask, layer=0):
        allowed, rope = self._backbone_context(key_mask)
        return _qwen_block(
            self.p,
            f"backbone.layer_{layer}",
            x,
            self.bb["heads"],
            self.bb["kv_heads"],
            self.bb["rms_eps"],
            allowed,
            rope,
        )

    def backbone(self, x, key_mask):
        allowed, rope = self._backbone_context(key_mask)
        for i in range(self.bb["layers"]):
            x = _qwen_block(
                self.p,
                f"backbone.layer_{i}",
                x,
                self.bb["heads"],
                self.bb["kv_heads"],
                self.bb["rms_eps"],
                allowed,
                rope,
            )
        return _rms_norm(self.p, "backbone.final_norm", x, self.bb["rms_eps"])

    # ---- heads -----------------------------------------------------------------------------

    def action_head(self, h):
        """h [B, T·K, d] (time-major; K = F in OFT) -> actions [B, T, F]."""
        p, b = self.p, h.shape[0]
        x = h.reshape(b, self.T, self.K * h.shape[-1])
        x = F.relu(_linear(p, "action_head.fc_in", _layer_norm(p, "action_head.norm_in", x, 1e-5)))
        for i in range(self.cfg["head_blocks"]):
            y = _layer_norm(p, f"action_head.block_{i}_norm", x, 1e-5)
            x = x + F.relu(_linear(p, f"action_head.block_{i}_fc", y))
        return _linear(p, "action_head.fc_out", _layer_norm(p, "action_head.norm_out", x, 1e-5))

    def future_decoder(self, action_hidden, vision_hidden, perm):
        """Causal decoder over [action tokens ; vision tokens in `perm` order] -> [B, N, d0]
        predictions scattered back to raster order."""
        p, dec = self.p, self.cfg["decoder"]
        perm = perm.long()
        b, n, d = vision_hidden.shape
        ordered = torch.gather(vision_hidden, 1, perm[..., None].expand(-1, -1, d))
        x = torch.cat([action_hidden, ordered], dim=1) + p["decoder.rank_embed"]
        s = x.shape[1]
        causal = torch.ones(s, s, dtype=torch.bool).tril()[None]
        for i in range(dec["layers"]):
            x = _qwen_block(
                p,
                f"decoder.layer_{i}",
                x,
                dec["heads"],
                dec["kv_heads"],
                self.bb["rms_eps"],
                causal,
                None,
            )
        y = _linear(
            p, "decoder.out_proj", _rms_norm(p, "decoder.final_norm", x[:, -n:], self.bb["rms_eps"])
        )
        out = torch.empty_like(y)
        out.scatter_(1, perm[..., None].expand(-1, -1, y.shape[-1]), y)  # out[perm[r]] = y[r]
        return out

    # ---- whole model -----------------------------------------------------------------------

    def _forward(self, f, proprio, tokens, token_mask):
        b, n = f.shape[:2]
        ta = self.T * self.K
        lang = self.language_tokens(tokens, token_mask)
        x = torch.cat(
            [
                self.projector(f),
                self.proprio_embed(proprio)[:, None],
                lang["out"],
                torch.zeros(b, ta, self.d),
            ],
            dim=1,
        )
        key_mask = torch.cat(
            [
                torch.ones(b, n + 1, dtype=torch.bool),
                lang["mask"],
                torch.ones(b, ta, dtype=torch.bool),
            ],
            dim=1,
        )
        h = self.backbone(x, key_mask)
        return self.action_head(h[:, -ta:]), h[:, -ta:], h[:, :n]

    def policy(self, agentview, wrist, proprio, tokens, token_mask):
        return self._forward(self.vision_encoder(agentview, wrist), proprio, tokens, token_mask)[0]

    def training_losses(self, batch, uniforms, train):
        """One training step's losses (SPEC §6 / paper Eq. total_loss) without augmentation;
        k-means of sample b is seeded by uniforms[b]."""
        img = {
            k: batch[k].float() / 255.0
            for k in (
                "agentview_rgb",
                "eye_in_hand_rgb",
                "future_agentview_rgb",
                "future_eye_in_hand_rgb",
            )
        }
        f_t = self.vision_encoder(img["agentview_rgb"], img["eye_in_hand_rgb"])
        actions, action_h, vision_h = self._forward(
            f_t, batch["proprio"], batch["tokens"], batch["token_mask"]
        )
        b = actions.shape[0]
        mask = batch["action_mask"].bool()
        l_action = torch.stack(
            [L.action_l1(actions[i], batch["actions"][i].float(), mask[i]) for i in range(b)]
        ).mean()
        # The auxiliary losses see the first aux_batch samples (0 or absent: all of them).
        b = train.get("aux_batch") or b
        img = {k: v[:b] for k, v in img.items()}
        action_h, vision_h = action_h[:b], vision_h[:b]
        with torch.no_grad():  # EMA target encoder: stop-gradient
            v_t = self.vision_encoder(img["agentview_rgb"], img["eye_in_hand_rgb"], "target_vision")
            v_tT = self.vision_encoder(
                img["future_agentview_rgb"], img["future_eye_in_hand_rgb"], "target_vision"
            )
        assign, perm = [], []
        for i in range(b):
            a, c = L.kmeans(
                v_tT[i], train["num_clusters"], uniforms[i], iters=train["kmeans_iters"]
            )
            assign.append(a)
            perm.append(L.p2p_order(v_tT[i], a, c) if train["reorder"] else torch.arange(len(a)))
        assign, perm = torch.stack(assign), torch.stack(perm)
        pred = self.future_decoder(action_h, vision_h, perm)
        with torch.no_grad():
            x_t, x_tT = self.projector(v_t), self.projector(v_tT)
            lang = self.token_embed(batch["tokens"][:b])
        lang_mask = batch["token_mask"][:b].bool()
        n = v_t.shape[1]
        if train["use_dpp"]:
            theta = torch.stack([L.dpp_scores(v_t[i], v_tT[i]) for i in range(b)])
        else:
            theta = torch.zeros(b, n)
        if train["use_sdg"] and train["use_dpp"]:
            omega = torch.stack(
                [
                    L.sdg_factor(
                        L.instruction_relevance(x_t[i], lang[i], lang_mask[i]),
                        L.instruction_relevance(x_tT[i], lang[i], lang_mask[i]),
                        train["tau"],
                        train["delta"],
                        train.get("tau_gain"),
                    )
                    for i in range(b)
                ]
            )
        else:
            omega = torch.ones(b, n)
        beta = (
            torch.stack([L.dgdp_weights(theta[i], omega[i]) for i in range(b)])
            if train["use_dpp"]
            else torch.zeros(b, n)
        )
        alpha = train["alpha"] if train["use_alpha"] else 0.0
        out = {
            "action": l_action,
            "v_t": v_t,
            "v_tT": v_tT,
            "assign": assign,
            "perm": perm,
            "pred": pred,
            "theta": theta,
            "omega": omega,
            "beta": beta,
        }
        total = train["lambda_action"] * l_action
        if train["use_p2p"]:
            out["p2p"] = torch.stack(
                [L.p2p_loss(pred[i], v_tT[i], assign[i], beta[i], alpha) for i in range(b)]
            ).mean()
            total = total + train["lambda_p2p"] * out["p2p"]
        if train["use_mc"]:
            out["mc"] = torch.stack(
                [
                    L.mc_loss(
                        pred[i],
                        v_tT[i],
                        train["k"],
                        train["m"],
                        train["tau_c"],
                        logits=train["mc_logits"],
                    )
                    for i in range(b)
                ]
            ).mean()
            total = total + train["lambda_mc"] * out["mc"]
        out["loss"] = total
        return out


def build_model(params, config):
    """params: {key: torch.Tensor} as stored in params.safetensors; config: the manifest's
    model config (leevla_jax.config.config_to_dict)."""
    return MirrorLEEVLA(params, config)
