"""Pretrained loading (SPEC §3, docs/PRETRAINED.md): tiny random Hugging Face models built with
`transformers` (Qwen2, Llama with an untied LM head, DINOv2 with registers, DINOv2, SigLIP), saved in HF format
(sharded, bf16, legacy names as the hub has them), loaded here and compared with transformers'
own forward pass; the fused encoder; errors; the tokenizer; LoRA; a few fine-tuning steps
through what `train.py --backbone --vision --lora-rank` calls.

Tolerance: max|ours - HF| <= 1e-4 * max|HF| per output ("1e-4 relative").
Our backbone is bidirectional (OpenVLA-OFT): HF runs with a full 4-D additive mask (padding keys
masked, nothing causal) and the same position ids (padding takes no position).
"""

import dataclasses
import json
import os
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from flax import traverse_util  # noqa: E402

from leevla_jax.config import SCALES, TRAIN_DEFAULTS  # noqa: E402
from leevla_jax.model import LEEVLA  # noqa: E402
from leevla_jax.model.backbone import Backbone, TokenEmbed  # noqa: E402
from leevla_jax.model.lora import lora_trainable_mask, merge_lora  # noqa: E402
from leevla_jax.model.pretrained import (  # noqa: E402
    HFCheckpoint,
    HFDirError,
    HFTokenizer,
    PretrainedLoadError,
    PretrainedRun,
    convert,
    hf_backbone,
    hf_vision,
    load_pretrained,
    pretrained_config,
)
from leevla_jax.model.pretrained.interpolate import resample_grid  # noqa: E402
from leevla_jax.model.vision import ViTTower, VisionEncoder  # noqa: E402

REL = 1e-4
FAST = {"xla_backend_optimization_level": 0}
IMG = SCALES["tiny"].image_size  # 16 px; the towers below use patch 4 -> 4x4 patches
WORDS = [
    "open",
    "close",
    "the",
    "drawer",
    "press",
    "button",
    "place",
    "bowl",
    "on",
    "plate",
    "push",
    "block",
    "left",
    "right",
    "put",
    "in",
    "top",
    "of",
    "red",
    "cup",
]


def rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    assert a.shape == b.shape, (a.shape, b.shape)
    return float(np.abs(a - b).max() / np.abs(b).max())


def perturb(model, seed):
    """Random weights everywhere (norm scales, LayerScale and biases too), so that a swapped or
    ignored tensor shows in the outputs."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.1 * torch.randn(p.shape, generator=g))
    return model.eval()


def write_tokenizer(path):
    from tokenizers import Tokenizer, models, pre_tokenizers

    vocab = {"[UNK]": 0, **{w: i + 1 for i, w in enumerate(WORDS)}}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.save(os.path.join(path, "tokenizer.json"))


def hf_mask(mask):
    """bool[B, S] key mask -> (additive 4-D mask [B, 1, S, S], position ids [B, S]) for HF."""
    b, s = mask.shape
    bias = np.where(mask[:, None, None, :], 0.0, -1e30).astype(np.float32)
    pos = np.maximum(np.cumsum(mask, axis=1) - 1, 0)
    return torch.tensor(np.broadcast_to(bias, (b, 1, s, s)).copy()), torch.tensor(pos)


@pytest.fixture(scope="module")
def dirs(tmp_path_factory):
    T = transformers
    root = tmp_path_factory.mktemp("hf")
    out = {}
    torch.manual_seed(0)
    qwen = perturb(
        T.Qwen2ForCausalLM(
            T.Qwen2Config(
                hidden_size=32,
                intermediate_size=48,
                num_hidden_layers=2,
                num_attention_heads=4,
                num_key_value_heads=2,
                vocab_size=64,
                tie_word_embeddings=True,
                rms_norm_eps=1e-6,
                rope_parameters={"rope_theta": 1e6, "rope_type": "default"},
                attn_implementation="eager",
            )
        ),
        1,
    )
    out["qwen"] = str(root / "qwen")
    qwen.save_pretrained(out["qwen"], max_shard_size="20KB")  # sharded: exercises the index
    write_tokenizer(out["qwen"])
    llama = perturb(
        T.LlamaForCausalLM(
            T.LlamaConfig(
                hidden_size=32,
                intermediate_size=40,
                num_hidden_layers=2,
                num_attention_heads=4,
                num_key_value_heads=4,
                vocab_size=48,
                rms_norm_eps=1e-5,
                rope_parameters={"rope_theta": 1e4, "rope_type": "default"},
                attn_implementation="eager",
            )
        ),
        2,
    )
    out["llama"] = str(root / "llama")
    llama.to(torch.bfloat16).save_pretrained(out["llama"])  # bf16 on disk, as released
    llama = T.LlamaForCausalLM.from_pretrained(
        out["llama"], dtype=torch.float32, attn_implementation="eager"
    ).eval()
    dino = perturb(
        T.Dinov2WithRegistersModel(
            T.Dinov2WithRegistersConfig(
                hidden_size=32,
                num_hidden_layers=3,
                num_attention_heads=2,
                mlp_ratio=2,
                patch_size=4,
                image_size=20,
                num_register_tokens=2,
                attn_implementation="eager",
            )
        ),
        3,
    )  # 5x5 -> 4x4
    out["dino"] = str(root / "dino")
    dino.save_pretrained(out["dino"])
    dino_plain = perturb(
        T.Dinov2Model(
            T.Dinov2Config(
                hidden_size=16,
                num_hidden_layers=2,
                num_attention_heads=2,
                mlp_ratio=3,
                patch_size=4,
                image_size=12,
                attn_implementation="eager",
            )
        ),
        4,
    )  # 3x3 -> 4x4 (upsampled)
    out["dino_plain"] = str(root / "dino_plain")
    dino_plain.save_pretrained(out["dino_plain"])
    siglip = perturb(
        T.SiglipVisionModel(
            T.SiglipVisionConfig(
                hidden_size=24,
                intermediate_size=40,
                num_hidden_layers=3,
                num_attention_heads=2,
                patch_size=4,
                image_size=IMG,
                attn_implementation="eager",
            )
        ),
        5,
    )
    out["siglip"] = str(root / "siglip")
    siglip.save_pretrained(out["siglip"])
    out["models"] = {
        "qwen": qwen,
        "llama": llama,
        "dino": dino,
        "dino_plain": dino_plain,
        "siglip": siglip,
    }
    out["root"] = root
    return out


# ---- backbones ---------------------------------------------------------------------------------


def _load_backbone(d):
    ck = HFCheckpoint(d)
    cfg = hf_backbone.backbone_config(ck)
    emb, bb = TokenEmbed(cfg.vocab, cfg.hidden), Backbone(cfg)
    abstract = {
        "embed": jax.eval_shape(
            lambda k: emb.init(k, jnp.zeros((1, 2), jnp.int32)), jax.random.key(0)
        )["params"],
        "backbone": jax.eval_shape(
            lambda k: bb.init(k, jnp.zeros((1, 2, cfg.hidden)), jnp.ones((1, 2), bool)),
            jax.random.key(0),
        )["params"],
    }
    loaded, report = convert([(hf_backbone.backbone_mapping(ck, cfg), ck)], abstract)
    params = traverse_util.unflatten_dict({k: jnp.asarray(v) for k, v in loaded.items()})

    def run(ids, mask):
        x = emb.apply({"params": params["embed"]}, jnp.asarray(ids))
        return np.asarray(bb.apply({"params": params["backbone"]}, x, jnp.asarray(mask)))

    return cfg, params, report, run


@pytest.mark.parametrize("name", ["qwen", "llama"])
def test_backbone_matches_transformers(dirs, name):
    cfg, params, report, run = _load_backbone(dirs[name])
    hf = dirs["models"][name]
    rng = np.random.default_rng(0)
    ids = rng.integers(0, cfg.vocab, (2, 9))
    mask = np.ones((2, 9), bool)
    mask[1, 6:] = False  # padded instruction: keys masked, no positions taken
    m4, pos = hf_mask(mask)
    with torch.no_grad():
        ref = hf.model(
            input_ids=torch.tensor(ids), attention_mask=m4, position_ids=pos
        ).last_hidden_state.numpy()
    h = run(ids, mask)
    assert rel_err(h, ref) < REL
    if name == "qwen":  # tied embeddings: logits = h @ table^T reproduce the LM head's
        with torch.no_grad():
            logits = hf(
                input_ids=torch.tensor(ids), attention_mask=m4, position_ids=pos
            ).logits.numpy()
        assert rel_err(h @ np.asarray(params["embed"]["table"]["embedding"]).T, logits) < REL
        assert cfg.tied_embeddings and cfg.qkv_bias and cfg.rope_theta == 1e6
    else:
        assert not cfg.qkv_bias and cfg.rms_eps == 1e-5 and cfg.rope_theta == 1e4
        assert cfg.kv_heads == cfg.heads == 4 and not cfg.tied_embeddings
        assert list(report.skipped.values()) == ["LM head: no language loss, none instantiated"]
    # Every other tensor of the file was used (Qwen ties: no lm_head saved).
    assert len(report.loaded) == 1 + 1 + cfg.layers * (2 + 7 + (3 if cfg.qkv_bias else 0))


QWEN25_05B = {
    "model_type": "qwen2",
    "hidden_size": 896,
    "intermediate_size": 4864,
    "num_hidden_layers": 24,
    "num_attention_heads": 14,
    "num_key_value_heads": 2,
    "vocab_size": 151936,
    "rms_norm_eps": 1e-6,
    "rope_theta": 1000000.0,
    "tie_word_embeddings": True,
    "hidden_act": "silu",
    "use_sliding_window": False,
}
LLAMA2_7B = {
    "model_type": "llama",
    "hidden_size": 4096,
    "intermediate_size": 11008,
    "num_hidden_layers": 32,
    "num_attention_heads": 32,
    "num_key_value_heads": 32,
    "vocab_size": 32000,
    "rms_norm_eps": 1e-5,
    "tie_word_embeddings": False,
    "hidden_act": "silu",
    "attention_bias": False,
}
DINOV2_L14_REG4 = {
    "model_type": "dinov2_with_registers",
    "hidden_size": 1024,
    "num_hidden_layers": 24,
    "num_attention_heads": 16,
    "mlp_ratio": 4,
    "patch_size": 14,
    "image_size": 518,
    "num_register_tokens": 4,
    "hidden_act": "gelu",
    "layer_norm_eps": 1e-6,
    "qkv_bias": True,
    "use_swiglu_ffn": False,
}
SIGLIP_SO400M = {
    "model_type": "siglip",
    "vision_config": {
        "hidden_size": 1152,
        "intermediate_size": 4304,
        "num_hidden_layers": 27,
        "num_attention_heads": 16,
        "patch_size": 14,
        "image_size": 384,
        "hidden_act": "gelu_pytorch_tanh",
        "layer_norm_eps": 1e-6,
    },
}


def _config_only_dir(path, config):
    """A model folder with the published config.json and a safetensors file without tensors."""
    os.makedirs(path)
    json.dump(config, open(os.path.join(path, "config.json"), "w"))
    header = b"{}"
    with open(os.path.join(path, "model.safetensors"), "wb") as f:
        f.write(len(header).to_bytes(8, "little") + header)
    return str(path)


def test_published_configs_give_the_paper_scales(tmp_path):
    """The hub's config.json of Qwen2.5-0.5B / Llama-2-7B / DINOv2-L/14-reg4 / SigLIP-SO400M/14
    describe exactly our mini-paper and large-paper scales (SPEC §3) at 224 px."""
    q, l_ = (_config_only_dir(tmp_path / n, c) for n, c in (("q", QWEN25_05B), ("l", LLAMA2_7B)))
    d, s = (
        _config_only_dir(tmp_path / n, c) for n, c in (("d", DINOV2_L14_REG4), ("s", SIGLIP_SO400M))
    )
    for scale, bb in (("mini-paper", q), ("large-paper", l_)):
        cfg, ckpts = pretrained_config(SCALES[scale], bb, [d, s])
        assert cfg == SCALES[scale] and ckpts.notes == (), ckpts.notes
    cfg, ckpts = pretrained_config(SCALES["mini-paper"], q, [s, d])  # order = channel order
    assert cfg.vision.towers == SCALES["mini-paper"].vision.towers[::-1] and ckpts.notes


# ---- vision towers -----------------------------------------------------------------------------


def _load_tower(d, feature_layer):
    ck = HFCheckpoint(d)
    tc = hf_vision.tower_config(ck, IMG, feature_layer)
    abstract = {
        "vision": {
            "tower_0": jax.eval_shape(
                lambda k: ViTTower(tc).init(k, jnp.zeros((1, IMG, IMG, 3))), jax.random.key(0)
            )["params"]
        }
    }
    loaded, report = convert([(hf_vision.tower_mapping(ck, tc, 0), ck)], abstract)
    p = traverse_util.unflatten_dict({k[2:]: jnp.asarray(v) for k, v in loaded.items()})
    return ck, tc, p, report


@pytest.fixture(scope="module")
def pixels():
    return np.random.default_rng(1).uniform(0, 1, (2, IMG, IMG, 3)).astype(np.float32)


def _hf_vision(ck, model, u, **kw):
    mean, std = hf_vision.pixel_stats(ck)
    px = torch.tensor(((u - mean) / std).astype(np.float32)).permute(0, 3, 1, 2)
    with torch.no_grad():
        return model(pixel_values=px, output_hidden_states=True, **kw)


@pytest.mark.parametrize("name", ["dino", "dino_plain", "siglip"])
@pytest.mark.parametrize("feature_layer", [-2, -1])
def test_tower_matches_transformers(dirs, pixels, name, feature_layer):
    """Our tower on x = 2u - 1 (the encoder's input) vs HF on the tower's own normalization of
    u: checks the folded normalization, position-embedding resampling (dino: 5x5 -> 4x4
    anti-aliased, dino_plain: 3x3 -> 4x4), prefix tokens and the feature layer."""
    ck, tc, p, report = _load_tower(dirs[name], feature_layer)
    out = _hf_vision(ck, dirs["models"][name], pixels)
    ref = out.last_hidden_state if feature_layer == -1 else out.hidden_states[feature_layer]
    ref = ref.numpy()[:, tc.num_prefix_tokens :]
    ours = ViTTower(tc).apply({"params": p}, jnp.asarray(2 * pixels - 1))
    assert rel_err(ours, ref) < REL
    assert tc.num_prefix_tokens == {"dino": 3, "dino_plain": 1, "siglip": 0}[name]
    reasons = set(report.skipped.values())
    if feature_layer == -2:
        assert any("after the feature layer" in r for r in reasons)
        assert any("final norm" in r for r in reasons)
    if name == "siglip":
        assert any("MAP" in r for r in reasons)


def test_siglip_at_another_resolution(dirs, tmp_path):
    """A SigLIP tower saved for 16 px run at 12 px (3x3): HF's interpolate_pos_encoding."""
    ck = HFCheckpoint(dirs["siglip"])
    tc = hf_vision.tower_config(ck, 12, -2)
    abstract = {
        "vision": {
            "tower_0": jax.eval_shape(
                lambda k: ViTTower(tc).init(k, jnp.zeros((1, 12, 12, 3))), jax.random.key(0)
            )["params"]
        }
    }
    loaded, _ = convert([(hf_vision.tower_mapping(ck, tc, 0), ck)], abstract)
    p = traverse_util.unflatten_dict({k[2:]: jnp.asarray(v) for k, v in loaded.items()})
    u = np.random.default_rng(2).uniform(0, 1, (1, 12, 12, 3)).astype(np.float32)
    out = _hf_vision(ck, dirs["models"]["siglip"], u, interpolate_pos_encoding=True)
    ours = ViTTower(tc).apply({"params": p}, jnp.asarray(2 * u - 1))
    assert rel_err(ours, out.hidden_states[-2].numpy()) < REL


@pytest.mark.parametrize("g_in,g_out", [(37, 16), (5, 4), (3, 5)])
@pytest.mark.parametrize("antialias", [False, True])
def test_resample_matches_torch(g_in, g_out, antialias):
    x = np.random.default_rng(g_in).normal(size=(g_in * g_in, 6))
    t = torch.nn.functional.interpolate(
        torch.tensor(x).reshape(1, g_in, g_in, 6).permute(0, 3, 1, 2),
        size=(g_out, g_out),
        mode="bicubic",
        align_corners=False,
        antialias=antialias,
    )
    ref = t.permute(0, 2, 3, 1).reshape(g_out * g_out, 6).numpy()
    np.testing.assert_allclose(resample_grid(x, g_out, antialias), ref, atol=1e-12)


# ---- the whole model ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def loaded(dirs):
    cfg, params, report = load_pretrained(
        SCALES["tiny"], jax.random.key(0), dirs["qwen"], [dirs["dino"], dirs["siglip"]]
    )
    return cfg, params, report


def test_fused_encoder_and_report(dirs, loaded, pixels):
    cfg, params, report = loaded
    assert cfg.vision.d0 == 32 + 24 and cfg.num_vision_tokens == 2 * 16
    assert cfg.backbone.hidden == 32 and cfg.decoder.heads == 4 and cfg.decoder.kv_heads == 2
    # Fused E_v on uint8 images (the model's input) = HF second-to-last layers concatenated.
    img = np.round(pixels * 255).astype(np.uint8)
    u = img.astype(np.float32) / 255
    feats = jax.jit(VisionEncoder(cfg.vision).apply, compiler_options=FAST)(
        {"params": params["vision"]}, jnp.asarray(img)
    )
    refs = []
    for name in ("dino", "siglip"):
        ck = HFCheckpoint(dirs[name])
        out = _hf_vision(ck, dirs["models"][name], u)
        pre = 3 if name == "dino" else 0
        refs.append(out.hidden_states[-2].numpy()[:, pre:])
    ref = np.concatenate(refs, axis=-1)
    assert rel_err(feats, ref) < REL
    # Report: the checkpoints fill embed / backbone / vision completely; the rest is new.
    tops = lambda paths: {p.split("/")[0] for p in paths}
    assert tops(report.loaded) == {"embed", "backbone", "vision"}
    assert tops(report.new) == {"projector", "proprio", "action_head", "decoder"}
    leaves = {
        "/".join(getattr(k, "key", str(k)) for k in p)
        for p, _ in jax.tree_util.tree_leaves_with_path(params)
    }
    assert set(report.loaded) | set(report.new) == leaves
    assert not set(report.loaded) & set(report.new)
    assert any("mask token" in r for r in report.skipped.values())
    assert "replaces scale 'tiny'" in report.summary()
    # The assembled LEEVLA runs on the loaded weights.
    ids, mask = HFTokenizer(dirs["qwen"]).encode("open the drawer", 6)
    b = 2
    acts = jax.jit(LEEVLA(cfg).apply, compiler_options=FAST)(
        {"params": params},
        jnp.asarray(img),
        jnp.asarray(img),
        jnp.zeros((b, 8)),
        jnp.tile(ids, (b, 1)),
        jnp.tile(mask, (b, 1)),
    )
    assert acts.shape == (b, cfg.chunk, cfg.action_dim) and bool(jnp.all(jnp.isfinite(acts)))


# ---- errors ------------------------------------------------------------------------------------


def _copy(src, dst):
    shutil.copytree(src, dst)
    return str(dst)


def _rewrite(d, fn):
    from safetensors.numpy import load_file, save_file

    path = os.path.join(d, "model.safetensors")
    tensors = fn(dict(load_file(path)))
    save_file(tensors, path, metadata={"format": "pt"})


def test_errors_list_every_problem(dirs, tmp_path):
    sig = _copy(dirs["siglip"], tmp_path / "siglip")
    _rewrite(
        sig,
        lambda t: {
            **{
                k: v
                for k, v in t.items()
                if k not in ("encoder.layers.0.mlp.fc1.bias", "encoder.layers.1.layer_norm1.weight")
            },
            "encoder.layers.0.extra_adapter.weight": np.zeros(3, np.float32),
        },
    )
    dino = _copy(dirs["dino"], tmp_path / "dino")
    _rewrite(dino, lambda t: {**t, "encoder.layer.0.mlp.fc1.weight": np.zeros((7, 32), np.float32)})
    with pytest.raises(PretrainedLoadError) as e:
        load_pretrained(SCALES["tiny"], jax.random.key(0), dirs["qwen"], [dino, sig])
    msg = str(e.value)
    assert (
        "2 missing tensors" in msg
        and "encoder.layers.0.mlp.fc1.bias" in msg
        and "encoder.layers.1.layer_norm1.weight" in msg
    )
    assert "1 unexpected tensors" in msg and "encoder.layers.0.extra_adapter.weight" in msg
    assert "shape mismatches" in msg and "encoder.layer.0.mlp.fc1.weight [7, 32]" in msg
    assert len(e.value.problems) == 3  # both directories in one error


def test_config_weight_disagreement_and_unsupported(dirs, tmp_path):
    q = _copy(dirs["qwen"], tmp_path / "qwen")
    cfg = json.load(open(os.path.join(q, "config.json")))
    json.dump(dict(cfg, intermediate_size=50), open(os.path.join(q, "config.json"), "w"))
    with pytest.raises(PretrainedLoadError, match=r"6 shape mismatches.*mlp/gate_proj/kernel"):
        load_pretrained(SCALES["tiny"], jax.random.key(0), q)
    json.dump(dict(cfg, model_type="gpt2"), open(os.path.join(q, "config.json"), "w"))
    with pytest.raises(
        PretrainedLoadError,
        match=r"model_type 'gpt2' is not a supported "
        r"language model.*qwen2.*llama",
    ):
        pretrained_config(SCALES["tiny"], q)
    json.dump(
        dict(
            cfg,
            model_type="llama",
            hidden_act="gelu",
            rope_parameters={"rope_type": "llama3", "rope_theta": 5e5},
        ),
        open(os.path.join(q, "config.json"), "w"),
    )
    with pytest.raises(PretrainedLoadError) as e:
        pretrained_config(SCALES["tiny"], q)
    assert (
        len(e.value.problems) == 2
        and "hidden_act 'gelu'" in str(e.value)
        and "llama3" in str(e.value)
    )
    with pytest.raises(PretrainedLoadError, match="not a supported vision tower"):
        pretrained_config(SCALES["tiny"], None, [dirs["qwen"]])


def test_bad_directories(dirs, tmp_path):
    with pytest.raises(HFDirError, match="not a directory"):
        HFCheckpoint(str(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(HFDirError, match="no config.json"):
        HFCheckpoint(str(tmp_path / "empty"))
    pick = tmp_path / "pickle"
    pick.mkdir()
    shutil.copy(os.path.join(dirs["siglip"], "config.json"), pick / "config.json")
    (pick / "pytorch_model.bin").write_bytes(b"\x80\x04")
    with pytest.raises(HFDirError, match="pickles are not read"):
        HFCheckpoint(str(pick))
    q = _copy(dirs["qwen"], tmp_path / "qwen")
    shard = sorted(f for f in os.listdir(q) if f.endswith(".safetensors"))[0]
    os.remove(os.path.join(q, shard))
    with pytest.raises(PretrainedLoadError, match=f"shard files that are missing.*{shard}") as e:
        pretrained_config(SCALES["tiny"], q, [str(tmp_path / "nope"), dirs["qwen"]])
    assert (
        len(e.value.problems) == 3
        and "not a directory" in str(e.value)
        and "not a supported vision tower" in str(e.value)
    )  # every folder's problem at once
    no_tok = _copy(dirs["siglip"], tmp_path / "sig")  # a model folder without tokenizer.json
    with pytest.raises(FileNotFoundError, match="no tokenizer.json"):
        HFTokenizer(no_tok)


def test_tokenizer_matches_transformers(dirs):
    tok = HFTokenizer(dirs["qwen"], vocab_limit=64)
    fast = transformers.PreTrainedTokenizerFast(
        tokenizer_file=os.path.join(dirs["qwen"], "tokenizer.json")
    )
    text = "put the red cup on top of the plate"
    ids, mask = tok.encode(text, 12)
    ref = fast(text)["input_ids"]
    assert ids[: len(ref)].tolist() == ref and mask.sum() == len(ref) == 9
    assert not ids[len(ref) :].any() and not mask[len(ref) :].any()
    with pytest.raises(ValueError, match="9 tokens, longer than max_len=8"):
        tok.encode(text, 8)
    with pytest.raises(ValueError, match="21 token ids but the backbone's embedding table has 16"):
        HFTokenizer(dirs["qwen"], vocab_limit=16)


def test_policy_and_evaluator_use_the_backbone_tokenizer(dirs, loaded):
    """A pretrained run is evaluated with its tokenizer.json, never with byte tokens."""
    from leevla_jax.evaluation.evaluator import token_table
    from leevla_jax.evaluation.rollout import policy_controller
    from leevla_jax.model.policy import Policy

    cfg = loaded[0]
    file = os.path.join(dirs["qwen"], "tokenizer.json")
    fast = transformers.PreTrainedTokenizerFast(tokenizer_file=file)
    texts = ["put the red cup on top of the plate", "open the drawer"]
    policy = Policy(cfg, tokenizer_file=file)
    ids, mask = token_table(texts, policy_controller(None, policy, None, None))
    assert ids.shape == (2, 16)  # padded to a multiple of 16
    for row, m, text in zip(ids, mask, texts):
        ref = fast(text)["input_ids"]
        assert row[: len(ref)].tolist() == ref and m.sum() == len(ref)
    with pytest.raises(ValueError, match="pass the pretrained backbone's tokenizer_file"):
        Policy(cfg)  # a non-byte vocabulary without its tokenizer


# ---- LoRA and fine-tuning ----------------------------------------------------------------------


def test_lora_starts_at_the_pretrained_function_and_merges(dirs, loaded):
    cfg, params, _ = loaded
    cfg_l, ckpts = pretrained_config(SCALES["tiny"], dirs["qwen"], lora_rank=4)
    assert cfg_l.backbone.lora_rank == 4 and cfg_l.backbone.lora_alpha == 4.0  # min(r, 16)
    x = jax.random.normal(jax.random.key(2), (2, 5, 32))
    m = jnp.array([[1, 1, 1, 1, 1], [1, 1, 1, 0, 0]], bool)
    fresh = Backbone(cfg_l.backbone).init(jax.random.key(3), x, m)["params"]
    maps = [(hf_backbone.backbone_mapping(ckpts.backbone, cfg_l.backbone), ckpts.backbone)]
    loaded_l, _ = convert(maps, {"embed": params["embed"], "backbone": fresh})
    flat = traverse_util.flatten_dict({"backbone": fresh})
    flat.update({k: jnp.asarray(v) for k, v in loaded_l.items() if k[0] == "backbone"})
    bb_l = traverse_util.unflatten_dict(flat)["backbone"]
    fns = {c: jax.jit(Backbone(c.backbone).apply, compiler_options=FAST) for c in (cfg, cfg_l)}
    run = lambda c, p: fns[c]({"params": p}, x, m)
    # B = 0 at the start: the LoRA backbone computes exactly the pretrained one.
    np.testing.assert_allclose(run(cfg_l, bb_l), run(cfg, params["backbone"]), rtol=1e-6, atol=1e-6)
    # With nonzero B: LoRA model == plain model with W + (alpha/r) A B.
    bb = jax.tree_util.tree_map_with_path(
        lambda p, v: (
            jax.random.normal(jax.random.key(len(str(p))), v.shape) * 0.1
            if p[-1].key == "lora_b"
            else v
        ),
        bb_l,
    )
    merged = merge_lora(bb, 4.0 / 4)
    assert jax.tree_util.tree_structure(merged) == jax.tree_util.tree_structure(params["backbone"])
    np.testing.assert_allclose(run(cfg_l, bb), run(cfg, merged), rtol=1e-5, atol=1e-5)
    assert float(jnp.abs(run(cfg_l, bb) - run(cfg_l, bb_l)).max()) > 1e-3  # adapters act
    mask = lora_trainable_mask(
        {"backbone": bb, "embed": params["embed"], "vision": params["vision"]}
    )
    assert not mask["backbone"]["layer_0"]["attn"]["q_proj"]["kernel"]
    assert mask["backbone"]["layer_0"]["attn"]["q_proj"]["lora_a"]
    assert not mask["embed"]["table"]["embedding"] and mask["vision"]["tower_0"]["pos_embed"]


def test_train_flags_parse():
    import train

    a = train.parse_args(
        ["--scale", "mini-paper", "--backbone", "/q", "--vision", "/d,/s", "--lora-rank", "32"]
    ).run.pretrained
    assert (a.backbone, a.vision, a.lora_rank) == ("/q", ("/d", "/s"), 32)
    b = train.parse_args([]).run.pretrained
    assert b.lora_rank == 0 and b.backbone is None and not b.used


def test_lora_finetune_steps(dirs, tmp_path):
    """What train.py runs: PretrainedRun -> step-0 checkpoint of the loaded weights ->
    training.train resumes from it with the frozen-leaf step. Backbone weights and token table
    stay bit-identical (weight decay included), adapters and heads move, the target encoder
    stays the loaded towers (frozen, SPEC §3)."""
    from leevla_jax.data import tokenizer as byte_tok
    from leevla_jax.training import Checkpointer, abstract_train_state, train

    tc = dataclasses.replace(TRAIN_DEFAULTS["tiny"], ema_decay=0.5, save_every=100)
    run = PretrainedRun(
        SCALES["tiny"],
        tc,
        backbone=dirs["qwen"],
        vision=[dirs["dino"], dirs["siglip"]],
        lora_rank=4,
    )
    assert run.train_cfg.ema_decay == 1.0  # pretrained towers -> frozen target
    cfg = run.model_cfg

    class FakeDataset:  # the LiberoDataset attributes tokenize_dataset rewrites
        instructions = ["open the drawer", "press the red button"]
        task_tokens = np.stack([byte_tok.encode(s, 20)[0] for s in instructions])
        task_token_mask = task_tokens > 0
        max_tokens = 20

    ds = FakeDataset()
    run.tokenize_dataset(ds)
    assert ds.max_tokens == 4 and ds.task_tokens[1].tolist() == [5, 3, 19, 6]
    ck = str(tmp_path / "ckpt")
    kw = run.prepare(
        ck, resume=False, num_tokens=ds.max_tokens, report_path=str(tmp_path / "load.json")
    )
    assert kw == {"resume": True, "trainable": lora_trainable_mask}
    new = json.load(open(tmp_path / "load.json"))["new"]
    assert (
        {p for p in new if p.startswith(("backbone", "embed", "vision"))}
        == {p for p in new if p.endswith(("lora_a", "lora_b"))}
        != set()
    )  # only adapters are new
    c = Checkpointer(ck)
    start, _ = c.restore(abstract_train_state(cfg, run.train_cfg, ds.max_tokens, run.trainable))
    c.close()
    # AdamW keeps moments for the trainable leaves only (optax.multi_transform / set_to_zero).
    mask = lora_trainable_mask(start.params)
    size = lambda tree: sum(np.size(x) for x in jax.tree_util.tree_leaves(tree))
    trainable_size = sum(
        np.size(p)
        for p, t in zip(jax.tree_util.tree_leaves(start.params), jax.tree_util.tree_leaves(mask))
        if t
    )
    assert trainable_size < size(start.params)
    assert size(start.opt_state) == 2 * trainable_size + 2  # mu, nu; two step counts
    # The step-0 checkpoint holds the HF weights.
    hf_q = HFCheckpoint(dirs["qwen"])
    qk = [n for n in hf_q.names() if n.endswith("layers.1.self_attn.q_proj.weight")][0]
    np.testing.assert_array_equal(
        start.params["backbone"]["layer_1"]["attn"]["q_proj"]["kernel"], hf_q.get(qk).T
    )

    rng = np.random.default_rng(0)
    b = 4

    def batch(step):
        img = lambda: rng.integers(0, 256, (b, IMG, IMG, 3), dtype=np.uint8)
        fi = np.arange(b) % 2
        return {
            "agentview_rgb": img(),
            "eye_in_hand_rgb": img(),
            "future_agentview_rgb": img(),
            "future_eye_in_hand_rgb": img(),
            "proprio": rng.uniform(-1, 1, (b, 8)).astype(np.float32),
            "actions": rng.uniform(-1, 1, (b, cfg.chunk, 7)).astype(np.float32),
            "action_mask": np.ones((b, cfg.chunk), bool),
            "tokens": ds.task_tokens[fi],
            "token_mask": ds.task_token_mask[fi],
        }

    state, metrics = train(
        cfg,
        run.train_cfg,
        batch,
        checkpoint_dir=ck,
        num_steps=2,
        num_tokens=ds.max_tokens,
        compiler_options=FAST,
        **kw,
    )
    assert int(state.step) == 2 and all(np.isfinite(v) for v in metrics.values())
    assert {"action", "p2p", "mc"} <= set(metrics)
    moved = jax.tree_util.tree_map(
        lambda a, b_: bool(np.any(np.asarray(a) != np.asarray(b_))), start.params, state.params
    )
    frozen = [
        m
        for m, t in zip(jax.tree_util.tree_leaves(moved), jax.tree_util.tree_leaves(mask))
        if not t
    ]
    assert frozen and not any(frozen)
    assert moved["backbone"]["layer_0"]["mlp"]["up_proj"]["lora_b"]
    assert all(jax.tree_util.tree_leaves(moved["projector"]))
    assert any(jax.tree_util.tree_leaves(moved["vision"]))  # online encoder fine-tuned
    for a, b_ in zip(
        jax.tree_util.tree_leaves(state.target_params),
        jax.tree_util.tree_leaves(start.params["vision"]),
    ):
        np.testing.assert_array_equal(a, b_)


def test_full_siglip_model_vision_tower(dirs, pixels, tmp_path):
    """A whole SiglipModel folder (text tower + `vision_model.` prefix), as released on the hub:
    its vision tower loads, the text tower and logit scale/bias are skipped with a reason."""
    T = transformers
    vis = dict(
        hidden_size=24,
        intermediate_size=40,
        num_hidden_layers=2,
        num_attention_heads=2,
        patch_size=4,
        image_size=IMG,
    )
    txt = dict(
        hidden_size=16,
        intermediate_size=24,
        num_hidden_layers=1,
        num_attention_heads=2,
        vocab_size=30,
        max_position_embeddings=8,
    )
    model = perturb(
        T.SiglipModel(
            T.SiglipConfig(text_config=txt, vision_config=vis, attn_implementation="eager")
        ),
        6,
    )
    model.save_pretrained(str(tmp_path / "siglip_full"))
    ck, tc, p, report = _load_tower(str(tmp_path / "siglip_full"), -2)
    assert ck.model_type == "siglip" and tc.width == 24 and tc.used_layers == 1
    out = _hf_vision(ck, model.vision_model, pixels)
    ours = ViTTower(tc).apply({"params": p}, jnp.asarray(2 * pixels - 1))
    assert rel_err(ours, out.hidden_states[-2].numpy()) < REL
    reasons = set(report.skipped.values())
    assert "SigLIP text tower / contrastive logit parameters" in reasons
    assert any(k.split(":")[-1].startswith("text_model.") for k in report.skipped)
