"""Parity suite (issue 8, SPEC §8): the independent PyTorch mirror (tests/torch_mirror) passes
`python -m leevla_jax.reference check` on the committed golden vectors, deliberately perturbed
mirrors FAIL it (each perturbation is a real porting slip), and bad input gives clear messages.

torch is a test-only extra (`pip install -e .[test,torch]`); without it the tests that need it
skip (through the `mirror` fixture) and the JAX-side reproduction tests still run.
"""

import io
import os
import shutil
import subprocess
import sys
import types

import numpy as np
import pytest

from leevla_jax.reference import check

torch = None  # imported by the `mirror` fixture (pytest.importorskip)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
GOLDEN = os.path.join(HERE, "golden")
MIRROR_PATH = os.path.join(HERE, "torch_mirror")
LOSS_SUITES = ("losses", "grads")


@pytest.fixture(scope="module")
def mirror():
    global torch
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)  # tiny tensors: threads only add contention on a shared 2-core box
    return check.load_impl(MIRROR_PATH)


def _failing(rows):
    return {r.item for r in rows if not r.ok}


def _variant(mirror, **overrides):
    """A copy of the mirror module with some functions replaced."""
    module = types.ModuleType("perturbed_mirror")
    module.__dict__.update({k: v for k, v in vars(mirror).items() if not k.startswith("__")})
    module.__dict__.update(overrides)
    return module


# --------------------------------------------------------------------------------------------
# The mirror passes
# --------------------------------------------------------------------------------------------


def test_mirror_passes_losses_and_grads(mirror):
    rows = check.check_directory(GOLDEN, mirror, LOSS_SUITES)
    assert rows and not _failing(rows), check.format_table([r for r in rows if not r.ok])
    # every stored output of every case was compared (no suite silently skipped)
    assert {r.suite for r in rows} == set(LOSS_SUITES)
    assert len(rows) >= 55
    worst = max(r.max_abs for r in rows if r.suite == "losses")
    assert worst <= 1e-5


def test_mirror_cosine_is_torch_cosine_similarity(mirror):
    """SPEC §2 says cosine is torch's current cosine_similarity; the tiny-norm case proves it."""
    z = np.load(os.path.join(GOLDEN, "cosine__tiny_norms.npz"))
    a, b = torch.from_numpy(z["in.a"]), torch.from_numpy(z["in.b"])
    ours = mirror.cosine(a, b)
    theirs = torch.nn.functional.cosine_similarity(a, b, dim=-1, eps=1e-8)
    np.testing.assert_allclose(ours.numpy(), theirs.numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(ours.numpy(), z["out.out"], rtol=1e-5, atol=1e-7)
    assert np.abs(z["out.out"][:8]).max() > 1e-3  # the clamp is active and visible


# --------------------------------------------------------------------------------------------
# Perturbed mirrors fail
# --------------------------------------------------------------------------------------------


def _cos_eps(eps):
    def cosine(a, b):
        return (a * b).sum(-1) / (
            torch.linalg.vector_norm(a, dim=-1).clamp_min(eps)
            * torch.linalg.vector_norm(b, dim=-1).clamp_min(eps)
        )

    return cosine


def _cos_old_torch(a, b):  # torch < 1.12: max(‖a‖·‖b‖, eps)
    na, nb = torch.linalg.vector_norm(a, dim=-1), torch.linalg.vector_norm(b, dim=-1)
    return (a * b).sum(-1) / (na * nb).clamp_min(1e-8)


def _perturbations(m):
    """name -> (replacement functions, items that must fail)."""

    def mutual_ties_high(sim, k=10, m_=5):
        # ties to the HIGHER index: rank a reversed copy, map indices back
        n = sim.shape[0]
        flipped = m.mutual_neighbors(sim.flip(0).flip(1), k, m_)
        return flipped.flip(0).flip(1) if n else flipped

    def p2p_order_ties_high(x, assign, centroids):
        perm = torch.arange(x.shape[0])
        rev = perm.flip(0)  # reverse first, then stable sorts: equal keys keep the higher index
        out = m.p2p_order(x[rev], assign[rev], centroids)
        return rev[out]

    def lse_with_self(pred, target, k=10, m_=5, tau_c=0.1, *, logits="pred"):
        target = target.detach()
        pos = m.mutual_neighbors(m.cosine_matrix(target, target), k, m_)
        other = pred if logits == "pred" else target
        s = m.cosine_matrix(pred, other) / tau_c
        lse = torch.logsumexp(s, dim=1)  # wrong: includes ℓ = i
        cnt = pos.sum(1)
        per = -torch.where(pos, s - lse[:, None], torch.zeros_like(s)).sum(1) / cnt.clamp_min(1)
        return per[cnt > 0].mean() if bool((cnt > 0).any()) else (pred * 0).sum()

    def p2p_no_stop_grad(pred, target, assign, beta, alpha=1.0):
        assign = assign.long()
        err = (alpha + beta) * (1.0 - m.cosine(pred, target))  # target/β not detached
        n = int(assign.max()) + 1
        sums = torch.zeros(n).index_add(0, assign, err)
        counts = torch.bincount(assign, minlength=n)
        return (sums[counts > 0] / counts[counts > 0]).mean()

    def mc_no_stop_grad(pred, target, k=10, m_=5, tau_c=0.1, *, logits="pred"):
        pos = m.mutual_neighbors(m.cosine_matrix(target, target).detach(), k, m_)
        s = m.cosine_matrix(pred, pred if logits == "pred" else target) / tau_c  # target live
        eye = torch.eye(pred.shape[0], dtype=torch.bool)
        lse = torch.logsumexp(s.masked_fill(eye, float("-inf")), dim=1)
        cnt = pos.sum(1)
        per = -torch.where(pos, s - lse[:, None], torch.zeros_like(s)).sum(1) / cnt.clamp_min(1)
        return per[cnt > 0].mean() if bool((cnt > 0).any()) else (pred * 0).sum()

    def kmeans_shifted_first_seed(x, num_clusters, uniforms, *, iters=10):
        u = uniforms.clone()
        u[0, 0] = (u[0, 0] + 1.0 / x.shape[0]) % 1.0  # first seed = the next token: off by one
        return m.kmeans(x, num_clusters, u, iters=iters)

    def relevance_eps(x, c, c_mask):
        xn = x / torch.linalg.vector_norm(x, dim=-1, keepdim=True).clamp_min(1e-6)
        cn = c / torch.linalg.vector_norm(c, dim=-1, keepdim=True).clamp_min(1e-6)
        sims = (xn @ cn.T).masked_fill(~c_mask[None], float("-inf"))
        return sims.max(1).values if bool(c_mask.any()) else torch.zeros(x.shape[0])

    def sdg_threshold(r_t, r_tT, tau=1.0, delta=0.25, tau_gain=None):
        drift = ((r_tT - r_t) / tau).clamp(-delta, delta)
        if float(drift.max() - drift.min()) <= 1e-6:  # wrong threshold
            return torch.ones_like(drift)
        return m.sdg_factor(r_t, r_tT, tau, delta, tau_gain)

    return {
        "cosine_wrong_eps": ({"cosine": _cos_eps(1e-6)}, {"losses:cosine/tiny_norms:out"}),
        "cosine_old_torch_form": ({"cosine": _cos_old_torch}, {"losses:cosine/tiny_norms:out"}),
        "relevance_wrong_eps": (
            {"instruction_relevance": relevance_eps},
            {"losses:instruction_relevance/tiny_norms:out"},
        ),
        "sdg_wrong_threshold": (
            {"sdg_factor": sdg_threshold},
            {"losses:sdg_factor/tiny_spread:out"},
        ),
        "transposed_similarity": (
            {"mutual_neighbors": lambda s, k=10, m_=5: m.mutual_neighbors(s.T, k, m_)},
            {"losses:mutual_neighbors/asymmetric:neighbors"},
        ),
        "shifted_token_index": (
            {"dpp_scores": lambda v_t, v_tT: m.dpp_scores(v_t, torch.roll(v_tT, 1, 0))},
            {"losses:dpp_scores/basic:out", "grads:dpp_scores/basic:out"},
        ),
        "shifted_first_seed": (
            {"kmeans": kmeans_shifted_first_seed},
            {"losses:kmeans/basic:centroids"},
        ),
        "ties_to_higher_index_graph": (
            {"mutual_neighbors": mutual_ties_high},
            {"losses:mutual_neighbors/all_ties:neighbors"},
        ),
        "ties_to_higher_index_order": (
            {"p2p_order": p2p_order_ties_high},
            {"losses:p2p_order/duplicate_ties:out"},
        ),
        "logsumexp_includes_self": ({"mc_loss": lse_with_self}, {"losses:mc_loss/basic:loss"}),
        "p2p_missing_stop_gradient": (
            {"p2p_loss": p2p_no_stop_grad},
            {"grads:p2p_loss/basic:grad.target", "grads:p2p_loss/basic:grad.beta"},
        ),
        "mc_missing_stop_gradient": (
            {"mc_loss": mc_no_stop_grad},
            {"grads:mc_loss/pred_target_logits:grad.target"},
        ),
    }


PERTURBATIONS = sorted(_perturbations(types.SimpleNamespace()))


@pytest.mark.parametrize("name", PERTURBATIONS)
def test_perturbed_mirror_fails(mirror, name):
    overrides, must_fail = _perturbations(mirror)[name]
    rows = check.check_directory(GOLDEN, _variant(mirror, **overrides), LOSS_SUITES)
    failing = {f"{r.suite}:{r.item}" for r in rows if not r.ok}
    assert all(r.status == "FAIL" for r in rows if not r.ok), check.format_table(
        [r for r in rows if not r.ok]
    )  # a wrong value is FAIL, not ERROR
    assert must_fail <= failing, (name, sorted(failing))
    # only the perturbed functions fail: the others still pass
    perturbed = set(overrides)
    others = [r for r in rows if r.item.split("/")[0] not in perturbed]
    assert all(r.ok for r in others), name


def test_missing_stop_gradient_is_invisible_in_forward_values(mirror):
    """Why the grads suite exists: without it a missing detach passes."""
    overrides, _ = _perturbations(mirror)["p2p_missing_stop_gradient"]
    rows = check.check_directory(GOLDEN, _variant(mirror, **overrides), ("losses",))
    assert all(r.ok for r in rows)


# --------------------------------------------------------------------------------------------
# Bad input: one clear message per item, no traceback
# --------------------------------------------------------------------------------------------


def _run(directory, impl, suites=LOSS_SUITES):
    out = io.StringIO()
    rc = check.main(str(directory), impl, suites, out=out)
    text = out.getvalue()
    assert "Traceback" not in text
    return rc, text


@pytest.fixture()
def golden_copy(tmp_path):
    dst = tmp_path / "golden"
    shutil.copytree(GOLDEN, dst, ignore=shutil.ignore_patterns("model"))
    return dst


def test_main_exit_status_and_cli(tmp_path, mirror):
    rc, text = _run(GOLDEN, MIRROR_PATH, check.SUITES)
    assert rc == 0, text
    assert "kmeans/blobs:assign" in text and "training_losses:mc" in text
    assert text.strip().splitlines()[-1].endswith("passed")
    # the real command line, with a mirror whose cosine forgot the norms: exit status 1
    bad = tmp_path / "bad_mirror.py"
    bad.write_text(
        "import sys\n"
        "if 'jax' in sys.modules: raise RuntimeError('check imported jax')\n"
        f"sys.path.insert(0, {HERE!r})\n"
        "from torch_mirror.losses import *\n"
        "def cosine(a, b):\n    return (a * b).sum(-1)\n"
    )
    cmd = [
        sys.executable,
        "-m",
        "leevla_jax.reference",
        "check",
        GOLDEN,
        "--suites",
        "losses,grads",
        "--impl",
        str(bad),
    ]
    fail = subprocess.run(
        cmd, capture_output=True, text=True, cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT)
    )
    assert fail.returncode == 1, fail.stdout + fail.stderr
    assert "cosine/basic:out" in fail.stdout and "FAIL" in fail.stdout
    assert "kmeans/blobs:assign" in fail.stdout  # the other functions were still checked
    assert "Traceback" not in fail.stdout + fail.stderr


def test_missing_directory_and_impl(tmp_path, mirror):
    rc, text = _run(tmp_path / "nope", MIRROR_PATH)
    assert rc == 1 and "no such directory" in text
    rc, text = _run(GOLDEN, str(tmp_path / "no_impl.py"))
    assert rc == 1 and "no_impl.py" in text
    broken = tmp_path / "broken_impl.py"
    broken.write_text("raise RuntimeError('boom at import')\n")
    rc, text = _run(GOLDEN, str(broken))
    assert rc == 1 and "boom at import" in text


def test_missing_and_corrupt_manifest(golden_copy, mirror):
    os.remove(golden_copy / "grads" / "manifest.json")
    (golden_copy / "manifest.json").write_text("{not json")
    rc, text = _run(golden_copy, MIRROR_PATH)
    assert rc == 1
    assert "manifest.json: not valid JSON" in text
    assert os.path.join("grads", "manifest.json") + ": missing" in text


def test_manifest_version_mismatch(golden_copy, mirror):
    text = (golden_copy / "manifest.json").read_text().replace('"version": 1', '"version": 2')
    (golden_copy / "manifest.json").write_text(text)
    rc, out = _run(golden_copy, MIRROR_PATH, ("losses",))
    assert rc == 1 and "version 1" in out and "version 2" in out


def test_missing_and_corrupt_case_files(golden_copy, mirror):
    os.remove(golden_copy / "mc_loss__basic.npz")
    (golden_copy / "kmeans__blobs.npz").write_bytes(b"not a zip file")
    rows = check.check_directory(str(golden_copy), mirror, ("losses",))
    by_item = {r.item: r for r in rows}
    assert by_item["mc_loss/basic"].status == "ERROR"
    assert "mc_loss__basic.npz: missing" in by_item["mc_loss/basic"].message
    assert by_item["kmeans/blobs"].status == "ERROR"
    assert "unreadable" in by_item["kmeans/blobs"].message
    # every other case is still checked and passes
    assert sum(r.ok for r in rows) == len(rows) - 2 and len(rows) > 30


def test_impl_missing_a_function_or_raising(mirror):
    module = _variant(mirror)
    del module.kmeans

    def raising(*args, **kwargs):
        raise ValueError("shape mismatch in my port")

    module.mc_loss = raising
    rows = check.check_directory(GOLDEN, module, ("losses",))
    km = [r for r in rows if r.item.startswith("kmeans/")]
    assert km and all(r.status == "ERROR" and "has no function 'kmeans'" in r.message for r in km)
    mc = [r for r in rows if r.item.startswith("mc_loss/")]
    assert mc and all(
        r.status == "ERROR" and "ValueError: shape mismatch in my port" in r.message for r in mc
    )
    assert all(r.ok for r in rows if not r.item.startswith(("kmeans/", "mc_loss/")))
    table = check.format_table(rows)
    assert "failed or errored" in table and "Traceback" not in table


def test_wrong_output_shape_and_dtype(mirror):
    module = _variant(
        mirror,
        p2p_order=lambda x, assign, centroids: mirror.p2p_order(x, assign, centroids).float(),
        dpp_scores=lambda v_t, v_tT: mirror.dpp_scores(v_t, v_tT)[:-1],
    )
    rows = {r.item: r for r in check.check_directory(GOLDEN, module, ("losses",))}
    assert "expected an integer output" in rows["p2p_order/basic:out"].message
    assert "shape [31], expected [32]" in rows["dpp_scores/basic:out"].message


# --------------------------------------------------------------------------------------------
# The model suite (tiny scale): mirror passes, perturbed mirrors fail, bad input
# --------------------------------------------------------------------------------------------


def test_mirror_passes_model(mirror):
    rows = check.check_directory(GOLDEN, mirror, ("model",))
    assert rows and not _failing(rows), check.format_table([r for r in rows if not r.ok])
    items = {r.item.split(":")[0] for r in rows}
    assert items == {
        "vision_encoder",
        "projector",
        "proprio_embed",
        "token_embed",
        "backbone_block",
        "backbone",
        "action_head",
        "future_decoder",
        "policy",
        "training_losses",
        "vision_encoder_fused",
        "vision_encoder_compact",
        "language_tokens_compact",
        "backbone_compact",
        "action_head_compact",
        "policy_compact",
    }
    assert {r.item for r in rows if r.item.startswith("language_tokens_compact")} == {
        "language_tokens_compact:out",
        "language_tokens_compact:mask",
    }
    losses_ = {r.item for r in rows if r.item.startswith("training_losses:")}
    assert {
        "training_losses:action",
        "training_losses:p2p",
        "training_losses:mc",
        "training_losses:loss",
    } <= losses_
    assert all(r.max_rel <= 1e-4 for r in rows)


def _model_perturbations(mm):
    """name -> (subclass of the mirror model, items that must fail). mm: the mirror's model
    module."""
    base = mm.MirrorLEEVLA
    F = torch.nn.functional if torch is not None else None  # used only when a test runs

    class TransposedKernel(base):  # forgot kernel -> nn.Linear.weight transposition (square)
        def projector(self, f):
            p = dict(self.p)
            p["projector.fc3.kernel"] = p["projector.fc3.kernel"].T
            x = F.gelu(mm._linear(p, "projector.fc1", f))
            return mm._linear(p, "projector.fc3", F.gelu(mm._linear(p, "projector.fc2", x)))

    class RopeCountsPadding(base):  # RoPE positions 0..S-1 regardless of padding
        def _backbone_context(self, key_mask):
            allowed, _ = super()._backbone_context(key_mask)
            pos = torch.arange(key_mask.shape[1])[None].expand(key_mask.shape[0], -1)
            return allowed, mm._rope(pos, self.d // self.bb["heads"], self.bb["rope_theta"])

    class NoPaddingMask(base):  # attends to padded language slots
        def _backbone_context(self, key_mask):
            _, rope = super()._backbone_context(key_mask)
            s = key_mask.shape[1]
            return torch.ones(key_mask.shape[0], s, s, dtype=torch.bool), rope

    class DecoderNotCausal(base):
        def future_decoder(self, action_hidden, vision_hidden, perm):
            orig = torch.Tensor.tril
            try:
                torch.Tensor.tril = lambda t, *a, **k: t  # the causal mask becomes all-True
                return super().future_decoder(action_hidden, vision_hidden, perm)
            finally:
                torch.Tensor.tril = orig

    class ScatterAsGather(base):  # out[r] = y[perm[r]] instead of out[perm[r]] = y[r]
        def future_decoder(self, action_hidden, vision_hidden, perm):
            raster = super().future_decoder(action_hidden, vision_hidden, perm)
            y = torch.gather(raster, 1, perm.long()[..., None].expand(-1, -1, raster.shape[-1]))
            return torch.gather(y, 1, perm.long()[..., None].expand(-1, -1, y.shape[-1]))

    class FeatureMajorActions(base):  # action tokens read as (F, T) instead of (T, F)
        def action_head(self, h):
            b, _, d = h.shape
            h = h.reshape(b, self.K, self.T, d).transpose(1, 2).reshape(b, self.T * self.K, d)
            return super().action_head(h)

    class UnitRangeImages(base):  # pixels in [0, 1] instead of [-1, 1]
        def _encode_view(self, images, prefix="vision"):
            return super()._encode_view((images.float() / 255.0 + 1.0) / 2.0 * 255.0, prefix)

    class OnlineTargets(base):  # targets from the online encoder instead of the EMA copy
        def vision_encoder(self, agentview, wrist, prefix="vision"):
            return super().vision_encoder(agentview, wrist, "vision")

    class PredTargetLogits(base):  # the wrong MC variant
        def training_losses(self, batch, uniforms, train):
            return super().training_losses(batch, uniforms, dict(train, mc_logits="pred_target"))

    def tower_variant(**change):  # a vision tower that misreads one config field
        class Variant(base):
            def _tower(self, prefix, t, images):
                return super()._tower(prefix, dict(t, **change), images)

        return Variant

    class TorchConvPadding(base):  # torch's symmetric padding=1 instead of XLA's SAME
        def _conv_tower(self, prefix, t, images):
            orig = mm._same_pad
            try:
                mm._same_pad = lambda size, k, stride: (k // 2, k // 2)
                return super()._conv_tower(prefix, t, images)
            finally:
                mm._same_pad = orig

    class ConvOneGroup(base):  # GroupNorm over all channels (groups=1) instead of `groups`
        def _conv_tower(self, prefix, t, images):
            return super()._conv_tower(prefix, dict(t, groups=1), images)

    class GroupsPaddedSlots(base):  # padded slots' embeddings enter the grouped projection
        def language_tokens(self, tokens, token_mask):
            out = super().language_tokens(tokens, torch.ones_like(token_mask, dtype=torch.bool))
            return {"out": out["out"], "mask": super().language_tokens(tokens, token_mask)["mask"]}

    class GroupMaskAll(base):  # a language group is valid only when all its tokens are
        def language_tokens(self, tokens, token_mask):
            out = super().language_tokens(tokens, token_mask)
            if self.g > 1:
                mask = F.pad(token_mask.bool(), (0, -token_mask.shape[1] % self.g))
                out["mask"] = mask.reshape(mask.shape[0], -1, self.g).all(-1)
            return out

    return {
        "conv_torch_padding": (
            TorchConvPadding,
            {"vision_encoder_compact:out", "policy_compact:out"},
        ),
        "conv_one_group": (ConvOneGroup, {"vision_encoder_compact:out"}),
        "lang_group_keeps_padding": (
            GroupsPaddedSlots,
            {"language_tokens_compact:out", "policy_compact:out"},
        ),
        "lang_group_mask_all": (
            GroupMaskAll,
            {"language_tokens_compact:mask", "policy_compact:out"},
        ),
        "ignores_layer_scale": (tower_variant(layer_scale=False), {"vision_encoder_fused:out"}),
        "ignores_prefix_tokens": (tower_variant(num_prefix_tokens=0), {"vision_encoder_fused:out"}),
        "transposed_kernel": (TransposedKernel, {"projector:out", "policy:out"}),
        "rope_counts_padding": (RopeCountsPadding, {"backbone_block:out", "backbone:out"}),
        "no_padding_mask": (NoPaddingMask, {"backbone_block:out", "policy:out"}),
        "decoder_not_causal": (DecoderNotCausal, {"future_decoder:out"}),
        "scatter_as_gather": (ScatterAsGather, {"future_decoder:out"}),
        "feature_major_actions": (FeatureMajorActions, {"action_head:out", "policy:out"}),
        "unit_range_images": (UnitRangeImages, {"vision_encoder:out", "policy:out"}),
        "online_encoder_targets": (OnlineTargets, {"training_losses:v_t", "training_losses:p2p"}),
        "mc_pred_target_logits": (PredTargetLogits, {"training_losses:mc"}),
    }


MODEL_PERTURBATIONS = sorted(_model_perturbations(types.SimpleNamespace(MirrorLEEVLA=object)))


@pytest.mark.parametrize("name", MODEL_PERTURBATIONS)
def test_perturbed_model_mirror_fails(mirror, name):
    cls, must_fail = _model_perturbations(mirror.model)[name]
    impl = _variant(mirror, build_model=lambda params, config: cls(params, config))
    rows = check.check_directory(GOLDEN, impl, ("model",))
    failing = {r.item for r in rows if not r.ok}
    assert all(r.status == "FAIL" for r in rows if not r.ok), check.format_table(
        [r for r in rows if not r.ok]
    )
    assert must_fail <= failing, (name, sorted(failing))


def test_gqa_head_mapping_is_checked(mirror, monkeypatch):
    """Query head h reads kv head h // (heads / kv_heads); tiling the kv heads instead fails."""
    orig = torch.Tensor.repeat_interleave

    def tiled(t, repeats, dim=None, **kw):
        if dim == 1 and isinstance(repeats, int):
            return t.repeat(1, repeats, 1, 1)
        return orig(t, repeats, dim=dim, **kw)

    monkeypatch.setattr(torch.Tensor, "repeat_interleave", tiled)
    rows = check.check_directory(GOLDEN, mirror, ("model",))
    failing = {r.item for r in rows if not r.ok}
    assert {"backbone_block:out", "future_decoder:out"} <= failing
    assert "vision_encoder:out" not in failing  # MHA (kv_heads == heads) is unaffected


def test_mirror_conv_tower_with_strided_stem(mirror):
    """`stem_stride` 2 (not in the golden vectors, whose ConvNet has the stride-1 stem): the
    Flax tower equals the mirror's on a 32 px image, and reading the stride as 1 does not."""
    import jax
    from flax.traverse_util import flatten_dict

    from leevla_jax.config import ConvTowerConfig, config_to_dict
    from leevla_jax.model.vision import ConvTower

    cfg = ConvTowerConfig(
        width=16, channels=(8, 16), image_size=32, stem=8, groups=4, stem_stride=2
    )
    assert cfg.grid == 4 and config_to_dict(cfg)["stem_stride"] == 2
    x = np.random.default_rng(3).uniform(-1, 1, (2, 32, 32, 3)).astype(np.float32)
    tower = ConvTower(cfg)
    fast = {"xla_backend_optimization_level": 0}  # the init's compile takes ~20 s at -O3 here
    params = jax.jit(tower.init, compiler_options=fast)(jax.random.key(0), x)["params"]
    ours = np.asarray(jax.jit(tower.apply, compiler_options=fast)({"params": params}, x))
    assert ours.shape == (2, 16, 16)
    model = mirror.build_model(
        {"t." + ".".join(k): torch.tensor(np.asarray(v)) for k, v in flatten_dict(params).items()},
        {"backbone": {"hidden": 16}, "chunk": 2, "action_dim": 7},
    )
    t = config_to_dict(cfg)
    theirs = model._conv_tower("t", t, torch.tensor(x)).numpy()
    np.testing.assert_allclose(theirs, ours, rtol=1e-4, atol=1e-5)
    with pytest.raises(RuntimeError):  # stride 1 gives an 8x8 map: 64 cells against 16 positions
        model._conv_tower("t", dict(t, stem_stride=1), torch.tensor(x))


def test_mirror_conv_tower_with_keypoints(mirror):
    """`keypoints` (spatial-softmax keypoints added to every cell; not in the golden vectors):
    the Flax tower equals the mirror's, and the keypoints change the cells."""
    import jax
    from flax.traverse_util import flatten_dict

    from leevla_jax.config import ConvTowerConfig, config_to_dict
    from leevla_jax.model.vision import ConvTower

    cfg = ConvTowerConfig(
        width=16, channels=(8, 16), image_size=16, stem=8, groups=4, keypoints=4, keypoint_stage=0
    )
    t = config_to_dict(cfg)
    assert t["keypoints"] == 4 and t["keypoint_stage"] == 0
    x = np.random.default_rng(4).uniform(-1, 1, (2, 16, 16, 3)).astype(np.float32)
    tower = ConvTower(cfg)
    fast = {"xla_backend_optimization_level": 0}
    params = jax.jit(tower.init, compiler_options=fast)(jax.random.key(1), x)["params"]
    params["keypoint_maps"]["bias"] = np.linspace(-1, 1, 4, dtype=np.float32)
    ours = np.asarray(jax.jit(tower.apply, compiler_options=fast)({"params": params}, x))
    assert ours.shape == (2, 16, 16)
    model = mirror.build_model(
        {"t." + ".".join(k): torch.tensor(np.asarray(v)) for k, v in flatten_dict(params).items()},
        {"backbone": {"hidden": 16}, "chunk": 2, "action_dim": 7},
    )
    theirs = model._conv_tower("t", t, torch.tensor(x)).numpy()
    np.testing.assert_allclose(theirs, ours, rtol=1e-4, atol=1e-5)
    without = model._conv_tower("t", dict(t, keypoints=0), torch.tensor(x)).numpy()
    assert np.abs(without - ours).max() > 1e-3


@pytest.fixture()
def model_copy(tmp_path):
    dst = tmp_path / "golden"
    shutil.copytree(GOLDEN, dst)
    return dst


def test_model_bad_input(model_copy, mirror):
    (model_copy / "model" / "params.safetensors").write_bytes(b"\x00\x01garbage")
    rows = check.check_directory(str(model_copy), mirror, ("model",))
    assert len(rows) == 1 and rows[0].status == "ERROR"
    assert "params.safetensors: unreadable" in rows[0].message

    shutil.copy(
        os.path.join(GOLDEN, "model", "params.safetensors"),
        model_copy / "model" / "params.safetensors",
    )
    os.remove(model_copy / "model" / "backbone.safetensors")
    impl = _variant(mirror)

    class NoDecoder(mirror.model.MirrorLEEVLA):
        future_decoder = None

    impl.build_model = lambda p, c: NoDecoder(p, c)
    rows = {r.item: r for r in check.check_directory(str(model_copy), impl, ("model",))}
    assert (
        rows["backbone"].status == "ERROR"
        and "backbone.safetensors: missing" in rows["backbone"].message
    )
    assert "has no method 'future_decoder'" in rows["future_decoder"].message
    assert "the impl raised TypeError" in rows["training_losses"].message  # calls the decoder
    assert rows["policy:out"].ok and rows["action_head:out"].ok  # the rest is still checked

    del impl.build_model
    rows = check.check_directory(str(model_copy), impl, ("model",))
    assert [r.item for r in rows] == ["(build_model)"]
    assert "has no function 'build_model'" in rows[0].message
    rc, text = _run(model_copy, MIRROR_PATH, ("model",))
    assert rc == 1 and "backbone.safetensors: missing" in text and "failed or errored" in text


def test_model_manifest_version_mismatch(model_copy, mirror):
    path = model_copy / "model" / "manifest.json"
    path.write_text(path.read_text().replace('"version": 1', '"version": 7'))
    rows = check.check_directory(str(model_copy), mirror, ("model",))
    assert len(rows) == 1 and "version 7" in rows[0].message


@pytest.fixture(scope="module")
def model_manifest():
    import json

    with open(os.path.join(GOLDEN, "model", "manifest.json")) as f:
        return json.load(f)


@pytest.fixture(scope="module")
def jax_model_items(model_manifest):
    """The JAX model's items on the committed batch seed (computed once: ~10 s of compiling)."""
    from leevla_jax.reference import golden_model

    return golden_model.compute_items(batch_seed=model_manifest["batch_seed"])


def test_jax_reproduces_model_golden(jax_model_items, model_manifest):
    """The committed model vectors are what the current JAX model computes (re-export with
    `python -m leevla_jax.reference export tests/golden` after a deliberate model change)."""
    items = jax_model_items["items"]
    assert set(jax_model_items["params"]) == set(model_manifest["params"]["keys"])
    entries = {e["name"]: e for e in model_manifest["items"]}
    assert set(items) == set(entries)
    for name, (inputs, outputs) in items.items():
        stored = check.read_safetensors(os.path.join(GOLDEN, "model", f"{name}.safetensors"))
        for k, v in inputs.items():  # raw inputs exactly; computed ones (module inputs) to
            if v.dtype.kind in "biu":  # rounding (XLA flags change the last bits)
                np.testing.assert_array_equal(stored[f"in.{k}"], v, err_msg=f"{name} input {k}")
            else:
                np.testing.assert_allclose(
                    stored[f"in.{k}"], v, rtol=1e-5, atol=1e-5, err_msg=f"{name} input {k}"
                )
        for k, v in outputs.items():
            tol = entries[name]["outputs"][k]
            np.testing.assert_allclose(
                v, stored[f"out.{k}"], rtol=tol["rtol"], atol=tol["atol"], err_msg=f"{name}:{k}"
            )


def test_model_export_writes_what_check_reads(
    jax_model_items, model_manifest, mirror, tmp_path, monkeypatch
):
    from leevla_jax.reference import golden_model

    monkeypatch.setattr(golden_model, "compute_items", lambda *a, **k: jax_model_items)
    manifest = golden_model.export(str(tmp_path))
    import json

    def strip(m):  # atol = 1e-4·max|exp| moves in the last bits with the XLA flags
        m = json.loads(json.dumps({k: v for k, v in m.items() if k != "jax_version"}))
        atols = [e["outputs"][k].pop("atol") for e in m["items"] for k in sorted(e["outputs"])]
        return m, np.array(atols)

    (ours, ours_atol), (committed, committed_atol) = strip(manifest), strip(model_manifest)
    assert ours == committed  # same layout, names, shapes, rtols
    np.testing.assert_allclose(ours_atol, committed_atol, rtol=1e-4)
    rows = check.check_directory(str(tmp_path), mirror, ("model",))
    assert rows and all(r.ok for r in rows), check.format_table(rows)


def test_grads_export_round_trip(tmp_path, mirror):
    from leevla_jax.reference import golden_grads

    golden_grads.export(str(tmp_path))
    rows = check.check_directory(str(tmp_path), mirror, ("grads",))
    assert len(rows) == 22 and all(r.ok for r in rows), check.format_table(rows)


def test_jax_reproduces_grads_golden():
    """The committed gradient vectors are what the loss library computes now, and the inputs are
    rebuilt identically (NumPy-seeded)."""
    import json

    from leevla_jax.reference import golden_grads

    sub = os.path.join(GOLDEN, "grads")
    with open(os.path.join(sub, "manifest.json")) as f:
        manifest = json.load(f)
    cases = golden_grads.build_cases()
    assert [c.name for c in cases] == [e["name"] for e in manifest["cases"]]
    for case, entry in zip(cases, manifest["cases"]):
        with np.load(os.path.join(sub, entry["file"]), allow_pickle=False) as z:
            for k, v in case.inputs.items():
                np.testing.assert_array_equal(z[f"in.{k}"], v, err_msg=case.name)
            got = golden_grads.run_case(case)
            assert {f"out.{k}" for k in got} == {k for k in z.files if k.startswith("out.")}
            for k, v in got.items():
                np.testing.assert_allclose(
                    v,
                    z[f"out.{k}"],
                    rtol=entry["rtol"],
                    atol=entry["atol"],
                    err_msg=f"{case.name}:{k}",
                )
        # the stop-gradient inputs have exactly zero stored gradient
        zero = {
            "p2p_loss": ("target", "beta"),
            "mc_loss": ("target",),
            "dgdp_weights": ("theta", "omega"),
        }.get(case.function, ())
        for k in zero:
            assert not np.any(got[f"grad.{k}"]), (case.name, k)
