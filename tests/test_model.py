"""LEEVLA model (SPEC §3): shapes, attention semantics, layers vs NumPy, action head, decoder
causality, parameter counts of the paper scales, and the inference path's independence from the
training-only decoder. Tiny scale; compiled functions shared through module fixtures."""

import dataclasses
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from leevla_jax.config import (
    DINOV2_L14,
    PUBLISHED_PARAMS,
    MINI_STRIDE1,
    SCALES,
    SIGLIP_SO400M14,
    TRAIN_DEFAULTS,
    get_scale,
    model_config_from_dict,
    config_to_dict,
    train_config_from_dict,
    with_ablations,
)
from leevla_jax.data import tokenizer
from leevla_jax.model import LEEVLA, Policy, init_params, inference_params, param_counts
from leevla_jax.model import image_ops, layers
from leevla_jax.model.decoder import FutureFeatureDecoder, gather_tokens, scatter_back
from leevla_jax.model.heads import ActionHead, LanguageGrouper
from leevla_jax.model.policy import published_tower_count

CFG = SCALES["tiny"]
B, M = 2, 16
FAST = {"xla_backend_optimization_level": 0}


@pytest.fixture(scope="module")
def params():
    return init_params(CFG, jax.random.key(0))


@pytest.fixture(scope="module")
def inputs():
    rng = np.random.default_rng(0)
    s = CFG.image_size
    av = rng.integers(0, 256, (B, s, s, 3), dtype=np.uint8)
    wr = rng.integers(0, 256, (B, s, s, 3), dtype=np.uint8)
    pr = rng.uniform(-1, 1, (B, CFG.proprio_dim)).astype(np.float32)
    ids, mask = zip(*[tokenizer.encode(t, M) for t in ("open the drawer", "push it")])
    return av, wr, pr, np.stack(ids), np.stack(mask)


@pytest.fixture(scope="module")
def forward():
    """Backbone + head from features: (params, f, proprio, tokens, mask) -> dict."""
    model = LEEVLA(CFG)
    return jax.jit(
        lambda p, *a: model.apply({"params": p}, *a, method=LEEVLA.forward), compiler_options=FAST
    )


@pytest.fixture(scope="module")
def encode():
    model = LEEVLA(CFG)
    return jax.jit(
        lambda p, *a: model.apply({"params": p}, *a, method=LEEVLA.encode), compiler_options=FAST
    )


# ---- shapes and structure ----------------------------------------------------------------------


def test_shapes(params, inputs, encode, forward):
    av, wr, pr, tok, msk = inputs
    f = encode(params, av, wr)
    n = CFG.num_vision_tokens
    assert f.shape == (B, n, CFG.vision.d0)
    # Both views through the same (shared) encoder, third-person first.
    f_av = encode(params, av, av)
    np.testing.assert_allclose(f[:, : n // 2], f_av[:, : n // 2], atol=1e-6)
    np.testing.assert_allclose(f_av[:, : n // 2], f_av[:, n // 2 :], atol=1e-6)
    out = forward(params, f, pr, tok, msk)
    assert out["actions"].shape == (B, CFG.chunk, CFG.action_dim)
    assert out["action_hidden"].shape == (B, CFG.num_action_tokens, CFG.backbone.hidden)
    assert out["vision_hidden"].shape == (B, n, CFG.backbone.hidden)
    assert set(params) == {
        "vision",
        "projector",
        "embed",
        "proprio",
        "backbone",
        "action_head",
        "decoder",
    }
    assert params["embed"]["table"]["embedding"].shape == (
        tokenizer.VOCAB_SIZE,
        CFG.backbone.hidden,
    )


def _feats(params, inputs, encode):
    av, wr, pr, tok, msk = inputs
    return np.asarray(encode(params, av, wr)), pr, tok, msk


def test_bidirectional_attention(params, inputs, encode, forward):
    """A change in a LATER token (the last valid language token, after the vision tokens) changes
    the outputs at EARLIER positions (vision hidden states)."""
    f, pr, tok, msk = _feats(params, inputs, encode)
    out = forward(params, f, pr, tok, msk)
    tok2 = tok.copy()
    last = int(msk[0].sum()) - 1
    tok2[0, last] = (tok2[0, last] % 200) + 3
    out2 = forward(params, f, pr, tok2, msk)
    assert np.abs(np.asarray(out2["vision_hidden"][0] - out["vision_hidden"][0])).max() > 1e-4
    np.testing.assert_array_equal(out2["vision_hidden"][1], out["vision_hidden"][1])


def test_language_padding_mask(params, inputs, encode, forward):
    """Changing a padded token id changes nothing; neither does the amount of padding (RoPE
    positions skip padding)."""
    f, pr, tok, msk = _feats(params, inputs, encode)
    out = forward(params, f, pr, tok, msk)
    tok2 = tok.copy()
    tok2[~msk] = 77
    out2 = forward(params, f, pr, tok2, msk)
    np.testing.assert_array_equal(out2["actions"], out["actions"])
    np.testing.assert_array_equal(out2["vision_hidden"], out["vision_hidden"])
    # 8 extra padded slots: same actions.
    tok3 = np.concatenate([tok, np.full((B, 8), 5, np.int32)], 1)
    msk3 = np.concatenate([msk, np.zeros((B, 8), bool)], 1)
    out3 = jax.jit(
        lambda p, *a: LEEVLA(CFG).apply({"params": p}, *a, method=LEEVLA.forward),
        compiler_options=FAST,
    )(params, f, pr, tok3, msk3)
    np.testing.assert_allclose(out3["actions"], out["actions"], atol=1e-5)


# ---- layers vs plain NumPy ---------------------------------------------------------------------


def test_rmsnorm_vs_numpy():
    x = np.random.default_rng(1).normal(size=(3, 5, 8)).astype(np.float32)
    m = layers.RMSNorm(1e-6)
    p = m.init(jax.random.key(0), x)
    w = np.random.default_rng(2).normal(size=8).astype(np.float32)
    p = {"params": {"scale": jnp.asarray(w)}}
    ref = np.empty_like(x)
    for idx in np.ndindex(x.shape[:-1]):
        v = x[idx].astype(np.float64)
        ref[idx] = v / np.sqrt(np.mean(v * v) + 1e-6) * w
    np.testing.assert_allclose(m.apply(p, x), ref, rtol=1e-5, atol=1e-6)


def _np_rope(x, pos, theta):
    """Loop reference: pair (i, i + D/2) of each head rotated by angle pos * theta^(-2i/D)."""
    b, s, h, d = x.shape
    out = np.empty_like(x, dtype=np.float64)
    for bi in range(b):
        for si in range(s):
            for hi in range(h):
                for i in range(d // 2):
                    a = pos[bi, si] * theta ** (-2.0 * i / d)
                    u, v = x[bi, si, hi, i], x[bi, si, hi, i + d // 2]
                    out[bi, si, hi, i] = u * np.cos(a) - v * np.sin(a)
                    out[bi, si, hi, i + d // 2] = u * np.sin(a) + v * np.cos(a)
    return out


def test_rope_vs_numpy():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(2, 5, 2, 8)).astype(np.float32)
    pos = np.array([[0, 1, 2, 3, 4], [0, 1, 1, 2, 7]])
    cos, sin = layers.rope_cos_sin(jnp.asarray(pos), 8, 10000.0)
    np.testing.assert_allclose(
        layers.apply_rope(jnp.asarray(x), cos, sin), _np_rope(x, pos, 10000.0), rtol=1e-4, atol=1e-5
    )


def _np_gqa(x, p, heads, kv_heads, key_mask, rope_pos, theta):
    """Plain NumPy grouped-query attention: loops over batch, heads, queries."""
    b, s, d = x.shape
    dh = d // heads
    lin = lambda name, n: x @ np.asarray(p[name]["kernel"]) + np.asarray(p[name]["bias"])
    q = lin("q_proj", heads * dh).reshape(b, s, heads, dh)
    k = lin("k_proj", kv_heads * dh).reshape(b, s, kv_heads, dh)
    v = lin("v_proj", kv_heads * dh).reshape(b, s, kv_heads, dh)
    q, k = _np_rope(q, rope_pos, theta), _np_rope(k, rope_pos, theta)
    out = np.zeros((b, s, heads, dh))
    g = heads // kv_heads
    for bi in range(b):
        for h in range(heads):
            kh = h // g
            for i in range(s):
                logits = np.array([q[bi, i, h] @ k[bi, j, kh] / np.sqrt(dh) for j in range(s)])
                logits = np.where(key_mask[bi], logits, -np.inf)
                w = np.exp(logits - logits.max())
                w /= w.sum()
                out[bi, i, h] = sum(w[j] * v[bi, j, kh] for j in range(s))
    return out.reshape(b, s, d) @ np.asarray(p["o_proj"]["kernel"])


def test_gqa_vs_numpy():
    rng = np.random.default_rng(4)
    b, s, d, heads, kvh = 2, 6, 16, 4, 2
    x = rng.normal(size=(b, s, d)).astype(np.float32)
    key_mask = np.ones((b, s), bool)
    key_mask[1, 3:5] = False
    attn = layers.GQAttention(heads, kvh, qkv_bias=True)
    pos = np.cumsum(key_mask, 1) - 1
    rope = layers.rope_cos_sin(jnp.asarray(np.maximum(pos, 0)), d // heads, 1e6)
    bias = layers.attention_bias(jnp.asarray(key_mask), False, s)
    p = attn.init(jax.random.key(1), x, bias, rope)["params"]
    p = jax.tree_util.tree_map(lambda a: a + 0.1 * rng.normal(size=a.shape).astype(np.float32), p)
    got = attn.apply({"params": p}, x, bias, rope)
    ref = _np_gqa(x, p, heads, kvh, key_mask, np.maximum(pos, 0), 1e6)
    np.testing.assert_allclose(got, ref, rtol=1e-4, atol=1e-4)


def test_swiglu_vs_numpy():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 8)).astype(np.float32)
    m = layers.SwiGLU(12)
    p = m.init(jax.random.key(0), x)["params"]
    g, u, dn = (
        np.asarray(p[k]["kernel"], np.float64) for k in ("gate_proj", "up_proj", "down_proj")
    )
    a = x @ g
    ref = ((a / (1 + np.exp(-a))) * (x @ u)) @ dn
    np.testing.assert_allclose(m.apply({"params": p}, x), ref, rtol=1e-4, atol=1e-6)


# ---- action head -------------------------------------------------------------------------------


def test_action_head_structure():
    """Parameters are exactly those of SPEC §3's head and the output matches a NumPy
    re-implementation of LN -> Linear(F·d, d) -> ReLU -> 2 x [x + ReLU(Linear(LN(x)))] -> LN ->
    Linear(d, F)."""
    t, f, d = 3, 7, 8
    head = ActionHead(t, f, 2)
    h = np.random.default_rng(6).normal(size=(2, t * f, d)).astype(np.float32)
    p = head.init(jax.random.key(0), h)["params"]
    shapes = {k: {kk: v.shape for kk, v in sub.items()} for k, sub in p.items()}
    assert shapes == {
        "norm_in": {"scale": (f * d,), "bias": (f * d,)},
        "fc_in": {"kernel": (f * d, d), "bias": (d,)},
        "block_0_norm": {"scale": (d,), "bias": (d,)},
        "block_0_fc": {"kernel": (d, d), "bias": (d,)},
        "block_1_norm": {"scale": (d,), "bias": (d,)},
        "block_1_fc": {"kernel": (d, d), "bias": (d,)},
        "norm_out": {"scale": (d,), "bias": (d,)},
        "fc_out": {"kernel": (d, f), "bias": (f,)},
    }
    rng = np.random.default_rng(7)
    p = jax.tree_util.tree_map(lambda a: a + 0.3 * rng.normal(size=a.shape).astype(np.float32), p)
    n = {k: {kk: np.asarray(v, np.float64) for kk, v in sub.items()} for k, sub in p.items()}

    def ln(x, q):
        mu, var = x.mean(-1, keepdims=True), x.var(-1, keepdims=True)
        return (x - mu) / np.sqrt(var + 1e-5) * q["scale"] + q["bias"]

    relu = lambda x: np.maximum(x, 0)
    x = h.reshape(2, t, f * d).astype(np.float64)  # token (t, f) -> row t, slot f (time-major)
    x = relu(ln(x, n["norm_in"]) @ n["fc_in"]["kernel"] + n["fc_in"]["bias"])
    for i in range(2):
        y = ln(x, n[f"block_{i}_norm"])
        x = x + relu(y @ n[f"block_{i}_fc"]["kernel"] + n[f"block_{i}_fc"]["bias"])
    ref = ln(x, n["norm_out"]) @ n["fc_out"]["kernel"] + n["fc_out"]["bias"]
    np.testing.assert_allclose(head.apply({"params": p}, h), ref, rtol=1e-4, atol=1e-5)


def test_action_head_one_token_per_step_vs_numpy():
    """K = 1 token per chunk step: the head reads each step's single hidden state (LN ->
    Linear(d, d) -> ...), checked against the same NumPy chain with K*d = d inputs."""
    t, f, d = 3, 7, 8
    head = ActionHead(t, f, 0, tokens_per_step=1)
    h = np.random.default_rng(16).normal(size=(2, t, d)).astype(np.float32)
    p = head.init(jax.random.key(0), h)["params"]
    assert p["fc_in"]["kernel"].shape == (d, d) and p["fc_out"]["kernel"].shape == (d, f)
    n = {k: {kk: np.asarray(v, np.float64) for kk, v in sub.items()} for k, sub in p.items()}
    ln = lambda x, q: (
        (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, keepdims=True) + 1e-5) * q["scale"]
        + q["bias"]
    )
    x = np.maximum(
        ln(h.astype(np.float64), n["norm_in"]) @ n["fc_in"]["kernel"] + n["fc_in"]["bias"], 0
    )
    ref = ln(x, n["norm_out"]) @ n["fc_out"]["kernel"] + n["fc_out"]["bias"]
    np.testing.assert_allclose(head.apply({"params": p}, h), ref, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="expected 3 action tokens"):
        head.apply({"params": p}, np.zeros((2, t * f, d), np.float32))


def test_language_grouper_vs_loop():
    """g = 4: slot j = Dense(concat of tokens 4j..4j+3, padded ones zeroed); valid = any valid;
    M = 10 is padded to 12 (3 slots). Checked against a per-slot loop."""
    g, b, m, d = 4, 2, 10, 5
    rng = np.random.default_rng(17)
    x = rng.normal(size=(b, m, d)).astype(np.float32)
    mask = np.zeros((b, m), bool)
    mask[0, :7], mask[1, :4] = True, True
    mod = LanguageGrouper(g)
    p = mod.init(jax.random.key(0), x, mask)["params"]
    y, ym = mod.apply({"params": p}, x, mask)
    kern, bias = np.asarray(p["fc"]["kernel"], np.float64), np.asarray(p["fc"]["bias"], np.float64)
    xp = np.concatenate([x * mask[..., None], np.zeros((b, 2, d), np.float32)], 1)
    mp = np.concatenate([mask, np.zeros((b, 2), bool)], 1)
    for i in range(b):
        for j in range(3):
            np.testing.assert_allclose(
                y[i, j], xp[i, g * j : g * j + g].reshape(-1) @ kern + bias, rtol=1e-5, atol=1e-6
            )
            assert bool(ym[i, j]) == bool(mp[i, g * j : g * j + g].any())
    assert ym.tolist() == [[True, True, False], [True, False, False]]


def test_compact_config_tokens_and_json():
    """ConvTower cells as patches, one action token per step, grouped language: the sequence
    length, the JSON round trip and the validation of the new fields."""
    import dataclasses
    from leevla_jax.config import ConvTowerConfig, VisionConfig

    conv = ConvTowerConfig(width=16, channels=(8, 16), image_size=16, stem=8, groups=4)
    cfg = dataclasses.replace(
        SCALES["tiny"], vision=VisionConfig((conv,)), action_tokens_per_step=1, lang_group=4
    )
    assert conv.grid == 4 and cfg.num_vision_tokens == 32 and cfg.num_action_tokens == 2
    assert cfg.seq_len(16) == 32 + 1 + 4 + 2
    assert model_config_from_dict(config_to_dict(cfg)) == cfg
    assert "lang_group" not in config_to_dict(SCALES["tiny"])  # old configs/manifests unchanged
    with pytest.raises(ValueError, match="lang_group"):
        dataclasses.replace(cfg, lang_group=3)
    with pytest.raises(ValueError, match="action_tokens_per_step"):
        dataclasses.replace(cfg, action_tokens_per_step=8)
    with pytest.raises(ValueError, match="divisible"):
        ConvTowerConfig(width=16, channels=(8, 16), image_size=18, stem=8, groups=4)
    with pytest.raises(ValueError, match="groups"):
        ConvTowerConfig(width=16, channels=(8, 12), image_size=16, stem=8, groups=8)
    strided = dataclasses.replace(conv, image_size=32, stem_stride=2)
    assert strided.grid == 4 and "stem_stride" not in config_to_dict(conv)
    with pytest.raises(ValueError, match="divisible by 8"):
        dataclasses.replace(conv, stem_stride=2, image_size=20)
    with pytest.raises(ValueError, match="stem_stride"):
        dataclasses.replace(conv, stem_stride=4)
    kp = dataclasses.replace(conv, keypoints=8, keypoint_stage=0)
    assert kp.num_patches == conv.num_patches and "keypoints" not in config_to_dict(conv)
    kp_cfg = dataclasses.replace(cfg, vision=VisionConfig((kp,)))
    assert model_config_from_dict(config_to_dict(kp_cfg)) == kp_cfg
    with pytest.raises(ValueError, match="keypoint_stage 2"):
        dataclasses.replace(conv, keypoints=8, keypoint_stage=2)
    with pytest.raises(ValueError, match="keypoints must be"):
        dataclasses.replace(conv, keypoints=-1)


def test_spatial_softmax_matches_plain_loop():
    """Per map: sum over pixels of softmax weight x pixel-centre coordinate, x along W."""
    from leevla_jax.model.vision import spatial_softmax

    maps = np.random.default_rng(5).normal(size=(2, 3, 5, 4)).astype(np.float32) * 3
    got = np.asarray(spatial_softmax(maps))
    want = np.zeros((2, 8))
    for b in range(2):
        for k in range(4):
            m = maps[b, :, :, k].astype(np.float64)
            w = np.exp(m - m.max())
            w /= w.sum()
            for i in range(3):
                for j in range(5):
                    want[b, 2 * k] += w[i, j] * (-1 + 2 * j / 4)
                    want[b, 2 * k + 1] += w[i, j] * (-1 + 2 * i / 2)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


# ---- future feature decoder --------------------------------------------------------------------


@pytest.fixture(scope="module")
def decoder_setup():
    d, d0, ta, n = 16, 6, 4, 10
    dec = FutureFeatureDecoder(SCALES["tiny"].decoder, d0)
    rng = np.random.default_rng(8)
    ah = rng.normal(size=(1, ta, d)).astype(np.float32)
    vh = rng.normal(size=(1, n, d)).astype(np.float32)
    perm = rng.permutation(n)[None].astype(np.int32)
    p = dec.init(jax.random.key(0), ah, vh, perm)
    fn = jax.jit(lambda p, a, v, pm: dec.apply(p, a, v, pm), compiler_options=FAST)
    return fn, p, ah, vh, perm


def test_decoder_causality_and_scatter_back(decoder_setup):
    fn, p, ah, vh, perm = decoder_setup
    n = vh.shape[1]
    pred = np.asarray(fn(p, ah, vh, perm))  # raster order
    ranked = pred[0, perm[0]]  # prediction at rank r
    r = 4
    vh2 = vh.copy()
    vh2[0, perm[0, r + 1 :]] += 3.0  # change the tokens of ranks > r
    ranked2 = np.asarray(fn(p, ah, vh2, perm))[0, perm[0]]
    np.testing.assert_array_equal(ranked2[: r + 1], ranked[: r + 1])
    assert np.abs(ranked2[r + 1 :] - ranked[r + 1 :]).max() > 1e-4
    # Every prediction sees every action token.
    ah2 = ah.copy()
    ah2[0, -1] += 3.0
    ranked3 = np.asarray(fn(p, ah2, vh, perm))[0, perm[0]]
    assert np.all(np.abs(ranked3 - ranked).max(-1) > 1e-6)
    # Scatter-back: permuting the raster input consistently with perm -> same ranked outputs.
    x = np.arange(n * 2, dtype=np.float32).reshape(1, n, 2)
    g = np.asarray(gather_tokens(jnp.asarray(x), jnp.asarray(perm)))
    np.testing.assert_array_equal(g[0], x[0, perm[0]])
    np.testing.assert_array_equal(np.asarray(scatter_back(jnp.asarray(g), jnp.asarray(perm))), x)


# ---- inference path ------------------------------------------------------------------------------


def test_inference_ignores_decoder(params, inputs):
    """Same output and same compiled cost with and without the decoder parameters."""
    av, wr, pr, tok, msk = inputs
    pol = Policy(CFG)
    lite = inference_params(params)
    assert "decoder" not in lite
    f = jax.jit(pol.apply_tokens, compiler_options=FAST)
    a_full, a_lite = f(params, av, wr, pr, tok, msk), f(lite, av, wr, pr, tok, msk)
    np.testing.assert_array_equal(a_full, a_lite)

    # The model's own apply (which does not strip anything) never reads the decoder either:
    # same traced program and same XLA FLOP count with and without the decoder parameters.
    full_apply = lambda p: LEEVLA(CFG).apply({"params": p}, av, wr, pr, tok, msk)

    def cost(p):
        c = jax.jit(full_apply, compiler_options=FAST).lower(p).compile().cost_analysis()
        c = c[0] if isinstance(c, (list, tuple)) else c
        return c["flops"]

    eq_full = jax.make_jaxpr(full_apply)(params).jaxpr.eqns
    eq_lite = jax.make_jaxpr(full_apply)(lite).jaxpr.eqns
    assert [e.primitive.name for e in eq_full] == [e.primitive.name for e in eq_lite]
    assert cost(params) == cost(lite) > 0
    np.testing.assert_allclose(
        jax.jit(full_apply, compiler_options=FAST)(params), a_full, atol=1e-6
    )
    # Training path costs more: the decoder really is extra work that inference does not do.
    train_fwd = lambda p: LEEVLA(CFG).apply(
        {"params": p}, av, wr, pr, tok, msk, method=LEEVLA.init_all
    )
    assert len(jax.make_jaxpr(train_fwd)(params).jaxpr.eqns) > len(eq_full)


def test_policy_apply_string(params, inputs):
    av, wr, pr, tok, msk = inputs
    pol = Policy(CFG, compiler_options=FAST)
    obs = {"agentview_rgb": av[0], "eye_in_hand_rgb": wr[0], "proprio": pr[0]}
    a = pol.apply(params, obs, "open the drawer")
    assert a.shape == (CFG.chunk, CFG.action_dim)
    ref = jax.jit(pol.apply_tokens, compiler_options=FAST)(
        params, av[:1], wr[:1], pr[:1], tok[:1], msk[:1]
    )
    np.testing.assert_allclose(a, ref[0], atol=1e-5)
    # OFT evaluation crop: the policy sees the centre 0.9-area crop, resized back.
    crop = Policy(CFG, crop_area=0.9, compiler_options=FAST)
    cropped = lambda im: np.asarray(
        jax.vmap(lambda x: image_ops.center_crop_resize(x, 0.9))(
            jnp.asarray(im, jnp.float32) / 255.0
        )
    )
    np.testing.assert_allclose(
        crop.apply(params, obs, "open the drawer"),
        pol.apply_tokens(params, cropped(av[:1]), cropped(wr[:1]), pr[:1], tok[:1], msk[:1])[0],
        atol=1e-5,
    )
    with pytest.raises(KeyError, match="proprio"):
        pol.apply(params, {"agentview_rgb": av[0], "eye_in_hand_rgb": wr[0]}, "x")


def test_random_shift_vs_numpy_and_in_augmentation():
    """DrQ's shift = np.pad(edge) + a window; in augment_batch one offset per sample and view,
    shared by frames t and t+T (DPP compares their cells); evaluation then sees the whole image."""
    from leevla_jax.config import TRAIN_DEFAULTS
    from leevla_jax.training.augment import augment_batch

    img = np.random.default_rng(3).uniform(0, 1, (8, 8, 3)).astype(np.float32)
    for off in [(0, 0), (2, 5), (4, 4), (8, 8), (8, 0)]:
        ref = np.pad(img, ((4, 4), (4, 4), (0, 0)), mode="edge")[off[0] : off[0] + 8, off[1] :]
        got = image_ops.shift(jnp.asarray(img), 4, jnp.asarray(off))
        np.testing.assert_array_equal(np.asarray(got), ref[:, :8])
    cfg = dataclasses.replace(
        TRAIN_DEFAULTS["mini"], shift_pixels=2, brightness=0, contrast=0, saturation=0, hue=0
    )
    u8 = np.random.default_rng(4).integers(0, 256, (6, 8, 8, 3), dtype=np.uint8)
    batch = {k: u8 for k in ("agentview_rgb", "eye_in_hand_rgb")}
    batch.update({"future_" + k: v[::-1].copy() for k, v in batch.items()})
    out = jax.jit(lambda b, k: augment_batch(b, k, cfg))(batch, jax.random.key(0))
    x = u8.astype(np.float32) / 255
    shifts = set()
    for name in ("agentview_rgb", "eye_in_hand_rgb"):
        for i in range(6):
            padded = [np.pad(v, ((2, 2), (2, 2), (0, 0)), mode="edge") for v in (x[i], x[::-1][i])]
            hits = [
                (a, b)
                for a in range(5)
                for b in range(5)
                if np.allclose(out[name][i], padded[0][a : a + 8, b : b + 8], atol=1e-6)
                and np.allclose(
                    out["future_" + name][i], padded[1][a : a + 8, b : b + 8], atol=1e-6
                )
            ]
            assert hits, (name, i)  # an integer window of the padded image, same for t and t+T
            shifts.add(hits[0])
    assert len(shifts) > 1  # offsets differ between samples
    assert cfg.inference_crop_area is None and TRAIN_DEFAULTS["mini"].inference_crop_area == 0.9


# ---- parameter counts --------------------------------------------------------------------------


def test_paper_scale_param_counts():
    """eval_shape only (nothing allocated): within 5% of the published models (SPEC §3)."""
    mini_paper = param_counts(SCALES["mini-paper"])
    qwen = mini_paper["backbone"] + mini_paper["embed"]  # tied embeddings
    assert abs(qwen / PUBLISHED_PARAMS["qwen2.5-0.5b"] - 1) < 0.05
    large = param_counts(SCALES["large-paper"])
    llama = large["backbone"] + large["embed"]  # LM head not instantiated (no LM loss)
    assert abs(llama / PUBLISHED_PARAMS["llama-2-7b"] - 1) < 0.05
    assert abs(published_tower_count(DINOV2_L14) / PUBLISHED_PARAMS["dinov2-vit-l14"] - 1) < 0.05
    assert (
        abs(published_tower_count(SIGLIP_SO400M14) / PUBLISHED_PARAMS["siglip-so400m14"] - 1) < 0.05
    )
    # The fused encoder (second-to-last layers, no heads) is what the model holds.
    assert SCALES["mini-paper"].vision.d0 == 2176
    assert SCALES["mini-paper"].vision.num_patches == 256
    assert mini_paper["vision"] < published_tower_count(DINOV2_L14) + published_tower_count(
        SIGLIP_SO400M14
    )


def test_mini_size_and_config_json():
    counts = param_counts(SCALES["mini"])
    assert counts["total"] == 1_948_311 and counts["vision"] == 411_920
    assert param_counts(MINI_STRIDE1)["total"] == 2_096_023  # the tower of sessions 6-23
    assert SCALES["mini"].vision.num_patches == 16 and SCALES["mini"].image_size == 64
    assert SCALES["mini"].seq_len(48) == 32 + 1 + 6 + 8
    for name in SCALES:
        cfg = get_scale(name)
        assert model_config_from_dict(config_to_dict(cfg)) == cfg
    tc = with_ablations(TRAIN_DEFAULTS["mini"], ["mc", "reorder"])
    assert not tc.aux.use_mc and not tc.aux.reorder and tc.aux.use_p2p
    assert train_config_from_dict(config_to_dict(tc)) == tc
    with pytest.raises(ValueError, match="valid scales"):
        get_scale("huge")
    with pytest.raises(ValueError, match="unknown ablation"):
        with_ablations(tc, ["nope"])


# ---- image ops ---------------------------------------------------------------------------------


def test_crop_resize_vs_opencv():
    import cv2

    img = np.random.default_rng(9).uniform(0, 1, (16, 16, 3)).astype(np.float32)
    side = np.sqrt(0.9)
    off = np.array([0.02, 0.03], np.float32)
    got = np.asarray(image_ops.crop_resize(jnp.asarray(img), 0.9, jnp.asarray(off)))
    # cv2 maps destination pixel centre to source: src = dst * side + off * n + side/2 - 1/2.
    m = np.array(
        [[side, 0, off[1] * 16 + 0.5 * side - 0.5], [0, side, off[0] * 16 + 0.5 * side - 0.5]],
        np.float32,
    )
    ref = cv2.warpAffine(
        img,
        m,
        (16, 16),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
    np.testing.assert_allclose(got, ref, atol=1e-5)
    np.testing.assert_allclose(
        image_ops.crop_resize(jnp.asarray(img), 1.0, jnp.zeros(2)), img, atol=1e-6
    )
