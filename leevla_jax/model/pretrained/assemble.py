"""Pretrained weights -> a full LEEVLA parameter tree (SPEC §3).

    cfg, ckpts = pretrained_config(scale_cfg, backbone="DIR", vision=["DINO", "SIGLIP"])
    params, report = load_params(cfg, ckpts, key)           # or load_pretrained(...) for both

The model config is the scale's (image size, chunk, action dims, decoder depth / FFN) with the
backbone and the vision towers replaced by what the directories' config.json describe (for
`mini-paper` with Qwen2.5-0.5B + DINOv2-L/14-reg4 + SigLIP-SO400M/14 that is the scale itself;
any other size is taken as it is and noted in the report). The decoder keeps the scale's depth
and FFN but takes the backbone's head layout (it runs at the backbone width).

Parameters the checkpoints cover (`embed`, `backbone`, `vision/tower_j`) must ALL come from the
files; the rest (projector, proprio, action head, decoder, LoRA adapters) is freshly
initialized from `key` and listed as `new` in the report. Missing tensors, unexpected tensors,
shape mismatches and unsupported architectures are collected over every directory and raised
together as one `PretrainedLoadError`.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import numpy as np
from flax import traverse_util

from leevla_jax.config import ModelConfig, VisionConfig
from leevla_jax.model.lora import LORA_LEAVES
from leevla_jax.model.pretrained import hf_backbone, hf_vision
from leevla_jax.model.pretrained.hf_dir import HFCheckpoint, HFDirError
from leevla_jax.model.pretrained.report import LoadReport, Mapping, PretrainedLoadError, path_str


@dataclasses.dataclass(frozen=True)
class Checkpoints:
    backbone: HFCheckpoint | None
    vision: tuple[HFCheckpoint, ...]
    feature_layer: int = -2
    notes: tuple[str, ...] = ()


def _open(d: str, problems: list) -> HFCheckpoint | None:
    try:
        return HFCheckpoint(d)
    except HFDirError as e:
        problems.append(str(e))
        return None


def pretrained_config(
    model_cfg: ModelConfig,
    backbone: str | None = None,
    vision: Sequence[str] = (),
    *,
    lora_rank: int = 0,
    lora_alpha: float | None = None,
    feature_layer: int = -2,
) -> tuple[ModelConfig, Checkpoints]:
    """Read the directories' configs (no weights) -> (model config, opened checkpoints).

    lora_alpha: default min(rank, 16) (OpenVLA-OFT)."""
    problems: list[str] = []
    bb = _open(backbone, problems) if backbone else None
    towers = [_open(v, problems) for v in vision]
    b = None
    if bb is not None:
        try:
            b = hf_backbone.backbone_config(bb)
        except PretrainedLoadError as e:
            problems += e.problems
    tcfgs = []
    for t in towers:
        if t is None:
            continue
        try:
            tcfgs.append(hf_vision.tower_config(t, model_cfg.image_size, feature_layer))
        except PretrainedLoadError as e:
            problems += e.problems
    if problems:  # unreadable folders and unsupported configs of ALL folders at once
        raise PretrainedLoadError(problems)
    cfg, notes = model_cfg, []
    if b is not None:
        if b != dataclasses.replace(model_cfg.backbone, lora_rank=0, lora_alpha=16.0):
            notes.append(
                f"backbone from {bb.directory} ({b.hidden} wide, {b.layers} layers, "
                f"{b.heads}/{b.kv_heads} heads, vocab {b.vocab}) replaces scale "
                f"{model_cfg.name!r}'s ({model_cfg.backbone.hidden} wide, "
                f"{model_cfg.backbone.layers} layers)"
            )
        cfg = dataclasses.replace(
            cfg,
            backbone=b,
            decoder=dataclasses.replace(cfg.decoder, heads=b.heads, kv_heads=b.kv_heads),
        )
    if lora_rank:
        alpha = float(min(lora_rank, 16) if lora_alpha is None else lora_alpha)
        cfg = dataclasses.replace(
            cfg,
            backbone=dataclasses.replace(cfg.backbone, lora_rank=int(lora_rank), lora_alpha=alpha),
        )
    if tcfgs:
        vc = VisionConfig(tuple(tcfgs))
        if len({t.grid for t in tcfgs}) != 1:
            raise PretrainedLoadError(
                [
                    f"the vision towers give different patch grids at "
                    f"{model_cfg.image_size} px: {[t.grid for t in tcfgs]}"
                ]
            )
        if vc != model_cfg.vision:
            notes.append(
                f"vision towers from {[t.directory for t in towers]} (widths "
                f"{[t.width for t in tcfgs]}, d0 = {vc.d0}) replace scale "
                f"{model_cfg.name!r}'s (d0 = {model_cfg.vision.d0})"
            )
        cfg = dataclasses.replace(cfg, vision=vc)
    return cfg, Checkpoints(bb, tuple(towers), feature_layer, tuple(notes))


def mappings(
    cfg: ModelConfig, ckpts: Checkpoints, fold_normalization: bool = True
) -> list[tuple[Mapping, HFCheckpoint]]:
    out = []
    if ckpts.backbone is not None:
        out.append((hf_backbone.backbone_mapping(ckpts.backbone, cfg.backbone), ckpts.backbone))
    for j, (t, tc) in enumerate(zip(ckpts.vision, cfg.vision.towers)):
        out.append((hf_vision.tower_mapping(t, tc, j, fold_normalization), t))
    return out


def _key(path) -> tuple[str, ...]:
    return tuple(getattr(k, "key", str(k)) for k in path)


def convert(maps: list[tuple[Mapping, HFCheckpoint]], abstract) -> tuple[dict, LoadReport]:
    """Run every rule; check names and shapes against `abstract` (a params pytree or its
    eval_shape). -> ({our path tuple: f32 array}, report without `new`). Raises one
    PretrainedLoadError listing every problem of every directory."""
    shapes = {_key(p): tuple(v.shape) for p, v in jax.tree_util.tree_leaves_with_path(abstract)}
    loaded, report, problems = {}, LoadReport(), []
    for m, ckpt in maps:
        rename = m.rename or {n: n for n in ckpt.names()}
        actual = {canon: n for n, canon in rename.items()}
        used, missing, bad = set(), [], []
        for rule in m.rules:
            absent = [s for s in rule.sources if s not in actual]
            if absent:
                missing += absent
                continue
            used.update(rule.sources)
            arrays = [ckpt.get(actual[s]) for s in rule.sources]
            src = [f"{actual[s]} {list(ckpt.shape(actual[s]))}" for s in rule.sources]
            try:
                out = rule.fn(*arrays)
            except (ValueError, IndexError) as e:
                bad.append(f"{', '.join(src)}: cannot be converted ({e})")
                continue
            for path, arr in out.items():
                want = shapes.get(path)
                if want is None:
                    bad.append(f"{', '.join(src)}: the model has no parameter {path_str(path)}")
                elif tuple(arr.shape) != want:
                    bad.append(
                        f"{', '.join(src)} -> {path_str(path)}: converted shape "
                        f"{list(arr.shape)}, the model expects {list(want)}"
                    )
                else:
                    loaded[path] = np.asarray(arr, np.float32)
                    report.loaded[path_str(path)] = [actual[s] for s in rule.sources]
        for canon, reason in m.skipped.items():
            if canon in actual:
                report.skipped[f"{m.directory}:{actual[canon]}"] = reason
        unexpected = sorted(actual[c] for c in actual if c not in used and c not in m.skipped)
        where = f"{m.directory} ({m.kind})"
        if missing:
            problems.append(f"{where}: {len(missing)} missing tensors: {sorted(set(missing))}")
        if unexpected:
            problems.append(f"{where}: {len(unexpected)} unexpected tensors: {unexpected}")
        if bad:
            problems.append(f"{where}: {len(bad)} shape mismatches: " + "; ".join(bad))
        if not (missing or unexpected or bad):
            left = sorted(
                path_str(p)
                for p in shapes
                if any(p[: len(c)] == c for c in m.covers)
                and p not in loaded
                and p[-1] not in LORA_LEAVES
            )
            if left:  # a rule gap: never leave a pretrained module partly random
                problems.append(f"{where}: parameters not filled from the checkpoint: {left}")
    if problems:
        raise PretrainedLoadError(problems)
    return loaded, report


def merge(params, loaded: dict):
    """params (nested dicts) with the leaves at `loaded`'s paths replaced."""
    flat = traverse_util.flatten_dict(params)
    for path, arr in loaded.items():
        flat[path] = jax.numpy.asarray(arr, flat[path].dtype)
    return traverse_util.unflatten_dict(flat)


def load_params(
    cfg: ModelConfig,
    ckpts: Checkpoints,
    key,
    *,
    params=None,
    fold_normalization: bool = True,
    num_tokens: int = 8,
):
    """-> (params with the pretrained parts loaded, LoadReport). `params`: a fresh tree to fill
    (default init_params(cfg, key)); everything not loaded keeps its initialization."""
    from leevla_jax.model.policy import abstract_params, init_params

    maps = mappings(cfg, ckpts, fold_normalization)
    loaded, report = convert(maps, abstract_params(cfg) if params is None else params)
    if params is None:
        params = init_params(cfg, key, num_tokens)
    report.new = sorted(
        path_str(_key(p))
        for p, _ in jax.tree_util.tree_leaves_with_path(params)
        if _key(p) not in loaded
    )
    report.notes = list(ckpts.notes)
    return merge(params, loaded), report


def load_pretrained(
    model_cfg: ModelConfig,
    key,
    backbone: str | None = None,
    vision: Sequence[str] = (),
    *,
    lora_rank: int = 0,
    feature_layer: int = -2,
    num_tokens: int = 8,
):
    """One call: -> (model config, params, LoadReport)."""
    cfg, ckpts = pretrained_config(
        model_cfg, backbone, vision, lora_rank=lora_rank, feature_layer=feature_layer
    )
    params, report = load_params(cfg, ckpts, key, num_tokens=num_tokens)
    return cfg, params, report
