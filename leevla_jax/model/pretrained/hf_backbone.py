"""Qwen2- and Llama-family language models (HF `Qwen2Model` / `Qwen2ForCausalLM` /
`LlamaModel` / `LlamaForCausalLM` directories) -> `BackboneConfig` + the rules that fill our
`embed` (token table) and `backbone` (blocks + final norm) subtrees (SPEC §3).

Our backbone runs the HF architecture with bidirectional attention (OpenVLA-OFT); the HF model
computes the same function when given a full (non-causal) attention mask, which is how
tests/test_pretrained.py compares them. No LM head exists here (no language loss): `lm_head` is
skipped, whether tied or not.
"""

from __future__ import annotations

import re

from leevla_jax.config import BackboneConfig
from leevla_jax.model.pretrained.hf_dir import HFCheckpoint
from leevla_jax.model.pretrained.report import Mapping, PretrainedLoadError, Rule

SUPPORTED = ("qwen2", "llama")
_PREFIXES = ("", "model.", "language_model.model.")


def _rope_theta(c: dict, problems: list) -> float:
    rp = c.get("rope_parameters") or {}
    scaling = c.get("rope_scaling") or None
    rtype = rp.get(
        "rope_type", (scaling or {}).get("rope_type", (scaling or {}).get("type", "default"))
    )
    if rtype not in ("default", None):
        problems.append(f"rope_type {rtype!r} (RoPE scaling) is not supported, only 'default'")
    theta = rp.get("rope_theta", c.get("rope_theta"))
    if theta is None:
        theta = 1e4  # the HF default for both families when the config says nothing
    return float(theta)


def backbone_config(ckpt: HFCheckpoint) -> BackboneConfig:
    """HF config.json -> BackboneConfig; every unsupported setting is listed in one error."""
    c, d = ckpt.config, ckpt.directory
    mt = c.get("model_type")
    if mt not in SUPPORTED:
        raise PretrainedLoadError(
            [
                f"{d}: model_type {mt!r} is not a supported language model "
                f"(supported: {list(SUPPORTED)})"
            ]
        )
    problems: list[str] = []
    need = (
        "hidden_size",
        "intermediate_size",
        "num_hidden_layers",
        "num_attention_heads",
        "vocab_size",
    )
    absent = [k for k in need if k not in c]
    if absent:
        raise PretrainedLoadError([f"{d}/config.json lacks {absent}"])
    hidden, heads = int(c["hidden_size"]), int(c["num_attention_heads"])
    kv = int(c.get("num_key_value_heads") or heads)
    if c.get("hidden_act", "silu") != "silu":
        problems.append(f"hidden_act {c['hidden_act']!r} (only silu / SwiGLU)")
    if hidden % heads or heads % kv:
        problems.append(f"hidden {hidden} / heads {heads} / kv heads {kv} do not divide")
    elif c.get("head_dim") not in (None, hidden // heads):
        problems.append(
            f"head_dim {c['head_dim']} != hidden_size / num_attention_heads = {hidden // heads}"
        )
    if c.get("mlp_bias"):
        problems.append("mlp_bias = true")
    if mt == "qwen2":
        qkv_bias = True  # Qwen2Attention always has q/k/v biases
        if c.get("use_sliding_window"):
            problems.append("use_sliding_window = true (only full attention)")
    else:
        qkv_bias = bool(c.get("attention_bias", False))
    if c.get("pretraining_tp", 1) not in (1, None):
        problems.append(f"pretraining_tp {c['pretraining_tp']}")
    theta = _rope_theta(c, problems)
    if problems:
        raise PretrainedLoadError([f"{d} ({mt}): unsupported {p}" for p in problems])
    return BackboneConfig(
        hidden=hidden,
        layers=int(c["num_hidden_layers"]),
        heads=heads,
        kv_heads=kv,
        ffn=int(c["intermediate_size"]),
        vocab=int(c["vocab_size"]),
        qkv_bias=qkv_bias,
        rope_theta=theta,
        rms_eps=float(c.get("rms_norm_eps", 1e-6)),
        tied_embeddings=bool(c.get("tie_word_embeddings", False)),
    )


def _t(x):
    return x.T  # torch Linear [out, in] -> flax kernel [in, out]


def backbone_mapping(ckpt: HFCheckpoint, cfg: BackboneConfig) -> Mapping:
    names = set(ckpt.names())
    prefix = next((p for p in _PREFIXES if p + "embed_tokens.weight" in names), "")
    rules = [
        Rule((prefix + "embed_tokens.weight",), lambda w: {("embed", "table", "embedding"): w})
    ]
    proj = [
        ("self_attn.q_proj", ("attn", "q_proj")),
        ("self_attn.k_proj", ("attn", "k_proj")),
        ("self_attn.v_proj", ("attn", "v_proj")),
        ("self_attn.o_proj", ("attn", "o_proj")),
        ("mlp.gate_proj", ("mlp", "gate_proj")),
        ("mlp.up_proj", ("mlp", "up_proj")),
        ("mlp.down_proj", ("mlp", "down_proj")),
    ]
    for i in range(cfg.layers):
        hf, ours = f"{prefix}layers.{i}.", ("backbone", f"layer_{i}")

        def put(path, ours=ours):
            return lambda x: {ours + path: x}

        def put_t(path, ours=ours):
            return lambda x: {ours + path: _t(x)}

        rules.append(Rule((hf + "input_layernorm.weight",), put(("input_norm", "scale"))))
        rules.append(
            Rule((hf + "post_attention_layernorm.weight",), put(("post_attn_norm", "scale")))
        )
        for h, o in proj:
            rules.append(Rule((f"{hf}{h}.weight",), put_t(o + ("kernel",))))
            if cfg.qkv_bias and h in ("self_attn.q_proj", "self_attn.k_proj", "self_attn.v_proj"):
                rules.append(Rule((f"{hf}{h}.bias",), put(o + ("bias",))))
    rules.append(
        Rule((prefix + "norm.weight",), lambda w: {("backbone", "final_norm", "scale"): w})
    )
    skipped = {}
    for n in names:
        if re.fullmatch(r"(model\.)?lm_head\.weight", n):
            skipped[n] = "LM head: no language loss, none instantiated"
        elif n.endswith("rotary_emb.inv_freq"):
            skipped[n] = "RoPE frequency buffer (recomputed from rope_theta)"
    return Mapping(
        ckpt.directory,
        f"{ckpt.model_type} backbone",
        tuple(rules),
        skipped,
        covers=(("embed",), ("backbone",)),
        rename={},
    )
