"""Golden vectors of the LEEVLA model at `tiny` scale (SPEC §3, §8): parameters, fixed inputs and
per-module outputs, plus the losses of one training step. Format: docs/parity.md.

    DIR/model/manifest.json
    DIR/model/params.safetensors      every parameter, key = the Flax path joined by "."
                                      ("backbone.layer_0.attn.q_proj.kernel"), Flax layouts;
                                      the EMA target encoder under "target_vision."
    DIR/model/<item>.safetensors      inputs "in.<name>", outputs "out.<name>"
    DIR/model/params.<extra>.safetensors   the extra models' parameters: "tiny-fused-vision"
                                      (two fused ViT towers) and "tiny-compact" (a ConvNet E_v,
                                      one action token per step, language grouped 4 to 1)

Parameters are the model's own tree (shapes from `jax.eval_shape` of its init) with values
redrawn from NumPy's seeded generator: kernels ~ N(0, 1/fan_in), biases ~ N(0, 0.1²), norm
scales ~ 1 + N(0, 0.1²), embeddings ~ N(0, 0.5²). The init's zero biases and unit scales would
hide a port that drops a bias or a norm scale; its 0.02 std would make attention near-uniform
and hide a wrong softmax scale. The target encoder gets its own draw, so a port that uses the
online encoder for the targets fails.

Each item isolates one module: its inputs are the tensors that module receives in the JAX
forward pass on the fixed batch, so drift in one module does not hide in another.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax import losses
from leevla_jax.config import (
    SCALES,
    TRAIN_DEFAULTS,
    ConvTowerConfig,
    VisionConfig,
    VisionTowerConfig,
    config_to_dict,
    flat_train_dict,
)
from leevla_jax.model import LEEVLA, abstract_params
from leevla_jax import fileio
from leevla_jax.reference import io

FORMAT = "leevla-golden-model"
VERSION = 1
SUBDIR = "model"
SCALE = "tiny"
BATCH, NUM_TOKENS = 2, 6
SEED = 0
# SPEC §8 / issue 8: modules within 1e-4 relative. Floats pass when
# |got − exp| ≤ atol + rtol·|exp| elementwise, with atol = 1e-4·max|exp| (normwise relative).
RTOL, REL_ATOL = 1e-4, 1e-4
# Items, in the order a port usually writes them; "method" is the name called on the impl's
# model object, "args" its positional inputs (docs/parity.md has the signatures).
ITEMS = (
    ("vision_encoder", ("agentview", "wrist")),
    ("projector", ("features",)),
    ("proprio_embed", ("proprio",)),
    ("token_embed", ("tokens",)),
    ("backbone_block", ("x", "key_mask")),
    ("backbone", ("x", "key_mask")),
    ("action_head", ("action_hidden",)),
    ("future_decoder", ("action_hidden", "vision_hidden", "perm")),
    ("policy", ("agentview", "wrist", "proprio", "tokens", "token_mask")),
    ("training_losses", ("batch", "uniforms")),
)
# XLA's backend optimizations cost far more compile time than they save on these tiny shapes.
_FAST_COMPILE = {"xla_backend_optimization_level": 0}
# A second, vision-only model: `tiny` with a fused two-tower E_v in the paper's style
# (Prismatic: DINOv2-like tower with prefix tokens and LayerScale, SigLIP-like tower with tanh
# GELU; second-to-last layer, no final norm; features concatenated channel-wise).
FUSED = "tiny-fused-vision"
FUSED_ITEMS = (("vision_encoder_fused", "vision_encoder", ("agentview", "wrist")),)
# A third model, the compact token layout: `tiny` with a ConvNet E_v (feature-map cells are the
# patches), one action token per chunk step and language tokens grouped 4 to 1 (lang_proj).
# Items: (item name, method, positional args).
COMPACT = "tiny-compact"
COMPACT_ITEMS = (
    ("vision_encoder_compact", "vision_encoder", ("agentview", "wrist")),
    ("language_tokens_compact", "language_tokens", ("tokens", "token_mask")),
    ("backbone_compact", "backbone", ("x", "key_mask")),
    ("action_head_compact", "action_head", ("action_hidden",)),
    ("policy_compact", "policy", ("agentview", "wrist", "proprio", "tokens", "token_mask")),
)
TRAIN_OUTPUTS = (
    "action",
    "p2p",
    "mc",
    "loss",
    "v_t",
    "v_tT",
    "assign",
    "perm",
    "pred",
    "theta",
    "omega",
    "beta",
)


# --------------------------------------------------------------------------------------------
# Parameters and inputs
# --------------------------------------------------------------------------------------------


def flatten(tree, prefix="") -> dict[str, np.ndarray]:
    """Nested dict -> {"a.b.c": array}, keys sorted."""
    out = {}
    for k in sorted(tree):
        v = tree[k]
        name = f"{prefix}{k}"
        if isinstance(v, dict) or hasattr(v, "items"):
            out.update(flatten(dict(v), name + "."))
        else:
            out[name] = v
    return out


def unflatten(flat: dict) -> dict:
    tree: dict = {}
    for name, v in flat.items():
        node = tree
        *path, leaf = name.split(".")
        for p in path:
            node = node.setdefault(p, {})
        node[leaf] = v
    return tree


def _draw(rng, name, shape):
    leaf = name.rsplit(".", 1)[-1]
    if leaf == "kernel":
        fan_in = int(np.prod(shape[:-1]))
        return rng.normal(0.0, 1.0 / math.sqrt(fan_in), shape)
    if leaf == "bias":
        return rng.normal(0.0, 0.1, shape)
    if leaf in ("scale", "ls1", "ls2"):
        return 1.0 + rng.normal(0.0, 0.1, shape)
    return rng.normal(0.0, 0.5, shape)  # embeddings, pos_embed, rank_embed, prefix tokens


def golden_params(cfg, seed: int = SEED) -> dict[str, np.ndarray]:
    """Flat {key: float32 array} of all LEEVLA parameters and the target encoder."""
    shapes = flatten(
        jax.tree_util.tree_map(
            lambda s: tuple(s.shape), abstract_params(cfg), is_leaf=lambda x: hasattr(x, "shape")
        )
    )
    rng = np.random.default_rng(seed)
    flat = {k: _draw(rng, k, s).astype(np.float32) for k, s in shapes.items()}
    target_rng = np.random.default_rng(seed + 1)
    for k, s in shapes.items():
        if k.startswith("vision."):
            flat["target_" + k] = _draw(target_rng, k, s).astype(np.float32)
    return flat


def fused_config():
    towers = (
        VisionTowerConfig(
            width=16,
            layers=3,
            heads=2,
            mlp_dim=32,
            patch=8,
            image_size=16,
            num_prefix_tokens=2,
            layer_scale=True,
            feature_layers=2,
            final_norm=False,
        ),
        VisionTowerConfig(
            width=8,
            layers=3,
            heads=2,
            mlp_dim=16,
            patch=8,
            image_size=16,
            gelu_approximate=True,
            map_head=True,
            feature_layers=2,
            final_norm=False,
        ),
    )
    return dataclasses.replace(SCALES[SCALE], name=FUSED, vision=VisionConfig(towers))


def compact_config():
    tower = ConvTowerConfig(width=16, channels=(8, 16), image_size=16, stem=8, blocks=1, groups=4)
    return dataclasses.replace(
        SCALES[SCALE],
        name=COMPACT,
        vision=VisionConfig((tower,)),
        action_tokens_per_step=1,
        lang_group=4,
    )


def golden_batch(cfg, seed: int = SEED) -> dict[str, np.ndarray]:
    """A fixed training batch (interface (C)) of BATCH samples, NUM_TOKENS language slots; the
    second sample has a padded instruction and a chunk that ran past the episode end."""
    rng = np.random.default_rng(seed + 2)
    s, b, t = cfg.image_size, BATCH, cfg.chunk
    img = lambda: rng.integers(0, 256, (b, s, s, 3)).astype(np.uint8)
    tokens = rng.integers(1, 257, (b, NUM_TOKENS)).astype(np.int32)
    token_mask = np.ones((b, NUM_TOKENS), bool)
    token_mask[1, 4:] = False
    tokens[~token_mask] = 0
    action_mask = np.ones((b, t), bool)
    action_mask[1, -1] = False
    return {
        "agentview_rgb": img(),
        "eye_in_hand_rgb": img(),
        "future_agentview_rgb": img(),
        "future_eye_in_hand_rgb": img(),
        "proprio": rng.uniform(-1, 1, (b, cfg.proprio_dim)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (b, t, cfg.action_dim)).astype(np.float32),
        "action_mask": action_mask,
        "tokens": tokens,
        "token_mask": token_mask,
    }


def golden_train_config():
    return dataclasses.replace(TRAIN_DEFAULTS[SCALE], augment=False)


TRAIN_FIELDS = (
    "lambda_action",
    "lambda_p2p",
    "lambda_mc",
    "use_p2p",
    "use_mc",
    "use_dpp",
    "use_sdg",
    "use_alpha",
    "reorder",
    "num_clusters",
    "kmeans_iters",
    "k",
    "m",
    "tau_c",
    "tau",
    "delta",
    "alpha",
    "mc_logits",
)


# --------------------------------------------------------------------------------------------
# Evaluating the items with the JAX model
# --------------------------------------------------------------------------------------------


def well_conditioned(v_tT, assign, centroids, perm, cfg_train, margin=1e-3) -> str | None:
    """None if the discrete decisions of the step are far from ties, else why not.

    The step makes discrete choices on float values: k-means argmins, the within-cluster
    distance order of `p2p_order` and the top-k/top-m lists of the MC graph. A choice that sits
    within rounding of a tie flips under any other (correct) float32 implementation. A
    two-member cluster is the common case: both members are exactly equidistant from their mean,
    so its order is decided by rounding. The golden batch is chosen to avoid all of these.
    """
    v = np.asarray(v_tT, np.float64)
    for i in range(v.shape[0]):
        d2 = ((v[i][:, None, :] - np.asarray(centroids[i], np.float64)[None]) ** 2).sum(-1)
        part = np.sort(d2, axis=1)
        if np.any(part[:, 1] - part[:, 0] <= margin * (1.0 + part[:, 0])):
            return f"sample {i}: a k-means assignment is near a tie"
        dist = np.sqrt(d2[np.arange(len(v[i])), assign[i]])
        for c in np.unique(assign[i]):
            members = np.sort(dist[assign[i] == c])
            if np.any(np.diff(members) <= margin * (1.0 + members[-1])):
                return f"sample {i}: cluster {c} has near-equidistant members"
        nv = v[i] / np.maximum(np.linalg.norm(v[i], axis=-1, keepdims=True), 1e-8)
        sim = nv @ nv.T
        np.fill_diagonal(sim, -np.inf)
        ranked = -np.sort(-sim, axis=1)
        for k in (cfg_train.aux.k, cfg_train.aux.m):
            if 0 < k < ranked.shape[1] - 1 and np.any(ranked[:, k - 1] - ranked[:, k] <= margin):
                return f"sample {i}: a top-{k} neighbour list is near a tie"
    return None


def compute_items(seed: int = SEED, max_tries: int = 64, batch_seed: int | None = None):
    """-> {"cfg", "params" (flat), "items": {item: (inputs, outputs)}, "batch_seed",
    "models": {name: (cfg, flat params)} (the extra models)}, arrays as NumPy.

    The batch is the first of golden_batch(seed + 10·try) whose training step is well
    conditioned (see `well_conditioned`); the parameters are fixed by `seed`. `batch_seed`
    (e.g. the manifest's) skips the search.
    """
    from leevla_jax.training.step import make_loss_fn

    cfg = SCALES[SCALE]
    flat = golden_params(cfg, seed)
    tree = unflatten({k: jnp.asarray(v) for k, v in flat.items()})
    target = tree.pop("target_vision")
    variables = {"params": tree}
    np_ = lambda x: np.asarray(x)

    # One training step's losses (no augmentation; k-means seeded by stored uniforms).
    train_cfg = golden_train_config()
    key = jax.random.PRNGKey(seed + 4)
    loss_fn = jax.jit(
        make_loss_fn(cfg, train_cfg, with_internals=True), compiler_options=_FAST_COMPILE
    )
    seeds = [batch_seed] if batch_seed is not None else [seed + 10 * a for a in range(max_tries)]
    for batch_seed in seeds:
        batch = golden_batch(cfg, batch_seed)
        _, (metrics, internals) = loss_fn(tree, target, batch, key)
        why = well_conditioned(
            internals["v_tT"],
            np_(internals["assign"]),
            np_(internals["centroids"]),
            np_(internals["perm"]),
            train_cfg,
        )
        if why is None:
            break
    else:
        raise RuntimeError(
            f"no well-conditioned golden batch among seeds {seeds[0]}..{seeds[-1]} ({why})"
        )
    _, k_km = jax.random.split(key)  # as the step splits it: (augmentation, k-means)
    b = batch["actions"].shape[0]
    uniforms = np.stack(
        [
            np_(losses.kmeans_seeding_uniforms(k, train_cfg.aux.num_clusters))
            for k in jax.random.split(k_km, b)
        ]
    )
    for i in range(b):  # the stored uniforms reproduce the step's clustering
        init = losses.kmeans_plus_plus_init(internals["v_tT"][i], uniforms[i])
        assign, _ = losses.lloyd(internals["v_tT"][i], init, train_cfg.aux.kmeans_iters)
        np.testing.assert_array_equal(np_(assign), np_(internals["assign"][i]))
    train_outs = {k: metrics[k] for k in ("action", "p2p", "mc", "loss")}
    train_outs.update({k: internals[k] for k in TRAIN_OUTPUTS[4:]})

    n = cfg.num_vision_tokens
    perm = np.stack([np.random.default_rng(seed + 3 + i).permutation(n) for i in range(b)])
    m = _module_outputs(
        cfg,
        variables,
        batch["agentview_rgb"],
        batch["eye_in_hand_rgb"],
        batch["proprio"],
        batch["tokens"],
        batch["token_mask"],
        perm.astype(np.int32),
    )
    av, wr = batch["agentview_rgb"], batch["eye_in_hand_rgb"]
    proprio, tokens, token_mask = batch["proprio"], batch["tokens"], batch["token_mask"]
    f, x, key_mask, action_h = m["f"], m["x"], m["key_mask"], m["action_hidden"]
    # The sequence assembled here must be the one forward() builds (else the items lie).
    np.testing.assert_allclose(
        np_(action_h), np_(m["h"][:, -cfg.num_action_tokens :]), rtol=1e-5, atol=1e-6
    )
    perm = np_(m["perm"])
    x_v, x_s, x_l, block0, h = m["x_v"], m["x_s"], m["x_l"], m["block0"], m["h"]
    pred, actions = m["pred"], m["actions"]
    out = {
        "action_hidden": action_h,
        "vision_hidden": m["vision_hidden"],
        "actions": m["head_actions"],
    }

    items = {
        "vision_encoder": ({"agentview": av, "wrist": wr}, {"out": f}),
        "projector": ({"features": f}, {"out": x_v}),
        "proprio_embed": ({"proprio": proprio}, {"out": x_s}),
        "token_embed": ({"tokens": tokens}, {"out": x_l}),
        "backbone_block": ({"x": x, "key_mask": key_mask}, {"out": block0}),
        "backbone": ({"x": x, "key_mask": key_mask}, {"out": h}),
        "action_head": ({"action_hidden": out["action_hidden"]}, {"out": out["actions"]}),
        "future_decoder": (
            {
                "action_hidden": out["action_hidden"],
                "vision_hidden": out["vision_hidden"],
                "perm": perm,
            },
            {"out": pred},
        ),
        "policy": (
            {
                "agentview": av,
                "wrist": wr,
                "proprio": proprio,
                "tokens": tokens,
                "token_mask": token_mask,
            },
            {"out": actions},
        ),
        "training_losses": (
            {**{f"batch.{k}": v for k, v in batch.items()}, "uniforms": uniforms},
            train_outs,
        ),
    }
    fused_cfg = fused_config()
    fused_flat = golden_params(fused_cfg, seed + 5)
    fused_tree = unflatten({k: jnp.asarray(v) for k, v in fused_flat.items()})
    fused_tree.pop("target_vision")
    items["vision_encoder_fused"] = (
        {"agentview": av, "wrist": wr},
        {"out": _encode(fused_cfg, {"params": fused_tree}, av, wr)},
    )
    # The compact model: its own parameter draw (seed + 7), the same batch; drawn after the
    # others so their vectors do not move.
    compact_cfg = compact_config()
    compact_flat = golden_params(compact_cfg, seed + 7)
    compact_tree = unflatten({k: jnp.asarray(v) for k, v in compact_flat.items()})
    compact_tree.pop("target_vision")
    # Sample 1's instruction padded after 3 tokens (not 4): its first group of 4 then mixes
    # valid and padded slots, so a port that does not zero the padded slots, or that counts a
    # group as valid only when all its tokens are, moves the actions.
    c_mask = token_mask.copy()
    c_mask[1, 3:] = False
    c_tokens = np.where(c_mask, tokens, 0).astype(np.int32)
    c = _compact_outputs(compact_cfg, {"params": compact_tree}, av, wr, proprio, c_tokens, c_mask)
    np.testing.assert_allclose(
        np_(c["action_hidden"]),
        np_(c["h"][:, -compact_cfg.num_action_tokens :]),
        rtol=1e-5,
        atol=1e-6,
    )
    items.update(
        {
            "vision_encoder_compact": ({"agentview": av, "wrist": wr}, {"out": c["f"]}),
            "language_tokens_compact": (
                {"tokens": c_tokens, "token_mask": c_mask},
                {"out": c["x_l"], "mask": c["l_mask"]},
            ),
            "backbone_compact": ({"x": c["x"], "key_mask": c["key_mask"]}, {"out": c["h"]}),
            "action_head_compact": (
                {"action_hidden": c["action_hidden"]},
                {"out": c["head_actions"]},
            ),
            "policy_compact": (
                {
                    "agentview": av,
                    "wrist": wr,
                    "proprio": proprio,
                    "tokens": c_tokens,
                    "token_mask": c_mask,
                },
                {"out": c["actions"]},
            ),
        }
    )
    items = {
        k: ({a: np_(v) for a, v in i.items()}, {a: np_(v) for a, v in o.items()})
        for k, (i, o) in items.items()
    }
    # Extra models carry only the parameters their items use (fused: E_v; compact: all but the
    # decoder and the target encoder).
    fused_vision = {k: v for k, v in fused_flat.items() if k.startswith("vision.")}
    compact_used = {
        k: v for k, v in compact_flat.items() if not k.startswith(("decoder.", "target_vision."))
    }
    return {
        "cfg": cfg,
        "params": flat,
        "items": items,
        "batch_seed": batch_seed,
        "models": {FUSED: (fused_cfg, fused_vision), COMPACT: (compact_cfg, compact_used)},
    }


@functools.partial(jax.jit, static_argnums=0, compiler_options=_FAST_COMPILE)
def _module_outputs(cfg, variables, av, wr, proprio, tokens, token_mask, perm):
    """Every module's input and output on the golden batch, in one compiled call."""
    model = LEEVLA(cfg)
    run = lambda fn, *a: model.apply(variables, *a, method=fn)
    f = run(LEEVLA.encode, av, wr)
    x_v = run(LEEVLA.project, f)
    x_s = run(lambda m, s: m.proprio(s), proprio)
    x_l = run(LEEVLA.embed_tokens, tokens)
    b, n = f.shape[:2]
    ta = cfg.num_action_tokens
    x = jnp.concatenate([x_v, x_s[:, None], x_l, jnp.zeros((b, ta, x_v.shape[-1]))], axis=1)
    key_mask = jnp.concatenate([jnp.ones((b, n + 1), bool), token_mask, jnp.ones((b, ta), bool)], 1)
    h, inter = model.apply(
        variables,
        x,
        key_mask,
        method=lambda m, x, k: m.backbone(x, k),
        capture_intermediates=True,
        mutable=["intermediates"],
    )
    out = run(LEEVLA.forward, f, proprio, tokens, token_mask)
    return {
        "f": f,
        "x_v": x_v,
        "x_s": x_s,
        "x_l": x_l,
        "x": x,
        "key_mask": key_mask,
        "h": h,
        "block0": inter["intermediates"]["backbone"]["layer_0"]["__call__"][0],
        "action_hidden": out["action_hidden"],
        "vision_hidden": out["vision_hidden"],
        "head_actions": out["actions"],
        "perm": perm,
        "pred": run(LEEVLA.predict_future, out["action_hidden"], out["vision_hidden"], perm),
        "actions": run(LEEVLA.__call__, av, wr, proprio, tokens, token_mask),
    }


@functools.partial(jax.jit, static_argnums=0, compiler_options=_FAST_COMPILE)
def _compact_outputs(cfg, variables, av, wr, proprio, tokens, token_mask):
    """The compact model's module inputs and outputs (grouped language, K = 1), one call."""
    model = LEEVLA(cfg)
    run = lambda fn, *a: model.apply(variables, *a, method=fn)
    f = run(LEEVLA.encode, av, wr)
    x_v = run(LEEVLA.project, f)
    x_s = run(lambda m, s: m.proprio(s), proprio)
    x_l, l_mask = run(
        lambda m, t, k: m.lang_proj(m.embed_tokens(t), k), tokens, token_mask.astype(bool)
    )
    b, n = f.shape[:2]
    ta = cfg.num_action_tokens
    x = jnp.concatenate([x_v, x_s[:, None], x_l, jnp.zeros((b, ta, x_v.shape[-1]))], axis=1)
    key_mask = jnp.concatenate([jnp.ones((b, n + 1), bool), l_mask, jnp.ones((b, ta), bool)], 1)
    h = run(lambda m, x, k: m.backbone(x, k), x, key_mask)
    out = run(LEEVLA.forward, f, proprio, tokens, token_mask)
    return {
        "f": f,
        "x_l": x_l,
        "l_mask": l_mask,
        "x": x,
        "key_mask": key_mask,
        "h": h,
        "action_hidden": out["action_hidden"],
        "head_actions": out["actions"],
        "actions": run(LEEVLA.__call__, av, wr, proprio, tokens, token_mask),
    }


@functools.partial(jax.jit, static_argnums=0, compiler_options=_FAST_COMPILE)
def _encode(cfg, variables, av, wr):
    return LEEVLA(cfg).apply(variables, av, wr, method=LEEVLA.encode)


def _tolerance(value: np.ndarray) -> dict:
    if value.dtype.kind in "biu":
        return {"rtol": 0.0, "atol": 0.0}
    scale = float(np.abs(value).max()) if value.size else 0.0
    return {"rtol": RTOL, "atol": max(REL_ATOL * scale, 1e-7)}


def export(directory: str) -> dict:
    import safetensors.numpy

    sub = os.path.join(directory, SUBDIR)
    os.makedirs(sub, exist_ok=True)
    result = compute_items()
    cfg, flat, items = result["cfg"], result["params"], result["items"]
    fileio.write_atomic(
        os.path.join(sub, "params.safetensors"), lambda f: f.write(safetensors.numpy.save(flat))
    )
    extra = {}
    for name, (mcfg, mflat) in result["models"].items():
        file = f"params.{name}.safetensors"
        fileio.write_atomic(
            os.path.join(sub, file), lambda f: f.write(safetensors.numpy.save(mflat))
        )
        extra[name] = {
            "config": config_to_dict(mcfg),
            "params": {"file": file, "keys": io.describe(mflat)},
        }
    train_cfg = golden_train_config()
    train_dict = flat_train_dict(train_cfg)
    train = {k: train_dict[k] for k in TRAIN_FIELDS} | {"tau_gain": None}
    kwargs = {"backbone_block": {"layer": 0}, "training_losses": {"train": train}}
    entries = []
    listing = (
        [(n, n, a, None) for n, a in ITEMS]
        + [(n, m, a, FUSED) for n, m, a in FUSED_ITEMS]
        + [(n, m, a, COMPACT) for n, m, a in COMPACT_ITEMS]
    )
    for name, method, args, model_name in listing:
        inputs, outputs = items[name]
        # np.array(order="C") keeps 0-d scalars 0-d (np.ascontiguousarray makes them [1]).
        arrays = {f"in.{k}": np.array(v, order="C") for k, v in inputs.items()}
        arrays.update({f"out.{k}": np.array(v, order="C") for k, v in outputs.items()})
        file = f"{name}.safetensors"
        fileio.write_atomic(
            os.path.join(sub, file), lambda f: f.write(safetensors.numpy.save(arrays))
        )
        described = io.describe(outputs)
        for k, v in outputs.items():
            described[k].update(_tolerance(v))
        entry = {
            "name": name,
            "method": method,
            "args": list(args),
            "file": file,
            "kwargs": kwargs.get(name, {}),
            "inputs": io.describe(inputs),
            "outputs": described,
        }
        if model_name:
            entry["model"] = model_name
        entries.append(entry)
    manifest = {
        "format": FORMAT,
        "version": VERSION,
        "jax_version": jax.__version__,
        "scale": SCALE,
        "seed": SEED,
        "batch_seed": result["batch_seed"],
        "config": config_to_dict(cfg),
        "train": train,
        "params": {"file": "params.safetensors", "keys": io.describe(flat)},
        "extra_models": extra,
        "items": entries,
    }
    fileio.write_json(os.path.join(sub, "manifest.json"), manifest)
    return manifest
