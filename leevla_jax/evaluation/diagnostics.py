"""Visual diagnostics (the paper's Figs. 3, 4, 7): per-patch DGDP weights θ, ω, β, instruction
relevance r and k-means cluster maps, overlaid on the camera images and written as PNGs.

Computed exactly as in training: θ from the EMA target encoder's features at t and t+T, r from
the projected tokens and the instruction embeddings (leevla_jax.losses.dgdp_batch), clusters
from p2p_structure on the target features of t+T. Frames come from demonstrations (pairs t, t+T).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax import fileio, losses
from leevla_jax.model import LEEVLA

MAPS = ("theta", "omega", "beta", "relevance", "clusters")
_PALETTE = (np.random.default_rng(0).uniform(40, 255, (64, 3))).astype(np.uint8)


def patch_maps(model_cfg, train_cfg, params, target_params, batch, key=None) -> dict:
    """-> {"theta", "omega", "beta", "relevance": f32[B, N], "clusters": i32[B, N]}, N = 2·N_v."""
    model = LEEVLA(model_cfg)
    target = {**params, "vision": target_params}
    call = lambda p, method, *a: model.apply({"params": p}, *a, method=method)
    v_t = call(target, LEEVLA.encode, batch["agentview_rgb"], batch["eye_in_hand_rgb"])
    v_tT = call(
        target, LEEVLA.encode, batch["future_agentview_rgb"], batch["future_eye_in_hand_rgb"]
    )
    x_t, x_tT = call(params, LEEVLA.project, v_t), call(params, LEEVLA.project, v_tT)
    lang = call(params, LEEVLA.embed_tokens, batch["tokens"])
    mask = jnp.asarray(batch["token_mask"], bool)
    # The full DGDP regardless of the run's ablation switches: the figures show the mechanism.
    aux = train_cfg.aux
    cfg = losses.AuxLossConfig(
        num_clusters=aux.num_clusters, kmeans_iters=aux.kmeans_iters, tau=aux.tau, delta=aux.delta
    )
    weights = losses.dgdp_batch(v_t, v_tT, x_t, x_tT, lang, mask, cfg)
    relevance = jax.vmap(losses.instruction_relevance)(x_t, lang, mask)
    structure = losses.p2p_structure(v_tT, jax.random.key(0) if key is None else key, cfg)
    out = {
        **{k: weights[k] for k in ("theta", "omega", "beta")},
        "relevance": relevance,
        "clusters": structure["assign"],
    }
    return {k: np.asarray(v) for k, v in out.items()}


def _overlay(image, grid_values, kind):
    import cv2

    h, w = image.shape[:2]
    g = int(round(np.sqrt(grid_values.size)))
    grid = grid_values.reshape(g, g)
    if kind == "clusters":
        colour = _PALETTE[grid % len(_PALETTE)]
    else:
        lo, hi = float(grid.min()), float(grid.max())
        norm = np.zeros_like(grid, np.float32) if hi - lo < 1e-12 else (grid - lo) / (hi - lo)
        colour = cv2.applyColorMap((255 * norm).astype(np.uint8), cv2.COLORMAP_JET)[..., ::-1]
    colour = cv2.resize(colour, (w, h), interpolation=cv2.INTER_NEAREST)
    return (0.45 * image + 0.55 * colour).astype(np.uint8)


def panel(images_by_view, maps: dict, index: int, scale: int = 4) -> np.ndarray:
    """One frame: a row per view ([image, θ, ω, β, r, clusters]) -> u8[rows·H·s, 6·W·s, 3]."""
    import cv2

    rows = []
    n_v = maps["theta"].shape[1] // len(images_by_view)
    for v, image in enumerate(images_by_view):
        cells = [image] + [
            _overlay(image, maps[k][index, v * n_v : (v + 1) * n_v], k) for k in MAPS
        ]
        rows.append(np.concatenate(cells, axis=1))
    full = np.concatenate(rows, axis=0)
    return cv2.resize(
        full, (full.shape[1] * scale, full.shape[0] * scale), interpolation=cv2.INTER_NEAREST
    )


def write_heatmaps(out_dir: str, model_cfg, train_cfg, params, target_params, batch) -> list[str]:
    """Write one PNG per frame of `batch` (interface (C) batch dict); returns the paths."""
    import cv2

    maps = patch_maps(model_cfg, train_cfg, params, target_params, batch)
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for i in range(maps["theta"].shape[0]):
        views = [np.asarray(batch["agentview_rgb"][i]), np.asarray(batch["eye_in_hand_rgb"][i])]
        path = os.path.join(out_dir, f"dgdp_{i:02d}.png")
        ok, buf = cv2.imencode(".png", panel(views, maps, i)[..., ::-1])
        if not ok:
            raise RuntimeError(f"could not encode {path}")
        fileio.write_bytes(path, buf.tobytes())
        paths.append(path)
    legend = os.path.join(out_dir, "README.txt")
    fileio.write_text(
        legend,
        "Each PNG: rows = agentview, eye_in_hand; columns = image, theta (DPP "
        "dynamism), omega (SDG factor), beta (DGDP weight), instruction relevance "
        "r_t, k-means clusters of the t+T target features. Colour maps are min-max "
        "normalized per map.\n",
    )
    return paths
