"""Batched entry points that the training step calls: DGDP weights, the P2P structure and the
SFFG losses for a whole batch in one jitted call (SPEC §2, ablation switches included).

Every single-sample function is vmapped; a batch loss is the mean over samples.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from leevla_jax.losses._checks import check_array, check_same_shape
from leevla_jax.losses.contrastive import mc_loss
from leevla_jax.losses.dgdp import dgdp_weights, dpp_scores, instruction_relevance, sdg_factor
from leevla_jax.losses.kmeans import kmeans, p2p_order
from leevla_jax.losses.p2p import p2p_loss


# Defined with the run config (one definition: TrainConfig.aux is one), re-exported here as
# interface (D)'s `losses.AuxLossConfig`.
from leevla_jax.config import AuxLossConfig  # noqa: E402


@functools.partial(jax.jit, static_argnames="cfg")
def p2p_structure(v_tT, key, cfg: AuxLossConfig):
    """Per-sample k-means of the target features of frame t+T and the decoder's token order.

    v_tT: [B, N, D] stop-gradient target features (both views, third-person first).
    Returns {"assign": i32[B, N], "centroids": f32[B, L, D], "perm": i32[B, N]}; perm is the
    P2P order, or arange(N) when cfg.reorder is False.
    """
    check_array("v_tT", v_tT, 3)
    b, n, _ = v_tT.shape
    v_tT = jax.lax.stop_gradient(v_tT)
    keys = jax.random.split(key, b)
    cluster = functools.partial(kmeans, num_clusters=cfg.num_clusters, iters=cfg.kmeans_iters)
    assign, centroids = jax.vmap(lambda x, k: cluster(x, key=k))(v_tT, keys)
    if cfg.reorder:
        perm = jax.vmap(p2p_order)(v_tT, assign, centroids)
    else:
        perm = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32), (b, n))
    return {"assign": assign, "centroids": centroids, "perm": perm}


def dgdp_batch(v_t, v_tT, x_t, x_tT, lang, lang_mask, cfg: AuxLossConfig):
    """θ, ω, β for a batch (stop-gradient). v_*: [B, N, D], x_*: [B, N, d], lang: [B, M, d]."""
    sg = jax.lax.stop_gradient
    v_t, v_tT, x_t, x_tT, lang = map(sg, (v_t, v_tT, x_t, x_tT, lang))
    b, n = v_t.shape[:2]
    if cfg.use_dpp:
        theta = jax.vmap(dpp_scores)(v_t, v_tT)
    else:
        theta = jnp.zeros((b, n), jnp.float32)
    if cfg.use_sdg:
        relevance = jax.vmap(instruction_relevance)
        r_t, r_tT = relevance(x_t, lang, lang_mask), relevance(x_tT, lang, lang_mask)
        omega = jax.vmap(lambda a, c: sdg_factor(a, c, cfg.tau, cfg.delta, cfg.tau_gain))(r_t, r_tT)
    else:
        omega = jnp.ones((b, n), jnp.float32)
    if cfg.use_dpp:
        beta = jax.vmap(dgdp_weights)(theta, omega)
    else:
        beta = jnp.zeros((b, n), jnp.float32)  # no DPP and no SDG: weights are α alone
    return {"theta": theta, "omega": omega, "beta": beta}


@functools.partial(jax.jit, static_argnames="cfg")
def auxiliary_losses(pred, v_t, v_tT, x_t, x_tT, lang, lang_mask, cfg: AuxLossConfig, *, structure):
    """L_P2P, L_MC and the DGDP weights for a batch (SPEC §2; paper Eqs. obs_pred, contrastive_loss).

    pred: [B, N, D] decoder predictions in raster order; v_t, v_tT: [B, N, D] target-encoder
    features of frames t and t+T; x_t, x_tT: [B, N, d] projected tokens; lang: [B, M, d]
    instruction embeddings; lang_mask: bool[B, M]; structure: the output of p2p_structure.
    Returns {"p2p", "mc"} (batch means; 0.0 when switched off) and {"theta", "omega", "beta"}
    [B, N]. Everything except pred is stop-gradient.
    """
    check_array("pred", pred, 3)
    for name, arr in (("v_t", v_t), ("v_tT", v_tT)):
        check_same_shape("pred", pred, name, arr)
    check_array("x_t", x_t, 3, shape=pred.shape[:2] + (None,))
    check_same_shape("x_t", x_t, "x_tT", x_tT)
    check_array("lang", lang, 3, shape=(pred.shape[0], None, x_t.shape[2]))
    check_array("lang_mask", lang_mask, 2, kind="bool", shape=lang.shape[:2])
    out = dgdp_batch(v_t, v_tT, x_t, x_tT, lang, lang_mask, cfg)
    target = jax.lax.stop_gradient(v_tT)
    zero = jnp.zeros((), jnp.float32)
    if cfg.use_p2p:
        alpha = cfg.effective_alpha
        per_sample = jax.vmap(lambda p, t, a, bt: p2p_loss(p, t, a, bt, alpha))(
            pred, target, structure["assign"], out["beta"]
        )
        out["p2p"] = jnp.mean(per_sample)
    else:
        out["p2p"] = zero
    if cfg.use_mc:
        per_sample = jax.vmap(
            lambda p, t: mc_loss(p, t, cfg.k, cfg.m, cfg.tau_c, logits=cfg.mc_logits)
        )(pred, target)
        out["mc"] = jnp.mean(per_sample)
    else:
        out["mc"] = zero
    return out


@functools.partial(jax.jit, static_argnames="cfg")
def sffg_dgdp(pred, v_t, v_tT, x_t, x_tT, lang, lang_mask, key, cfg: AuxLossConfig):
    """Everything in one call: structure (k-means, P2P order) + DGDP weights + L_P2P + L_MC.

    For callers whose prediction does not depend on the order (analysis, benchmarks); the
    training step calls p2p_structure first because the decoder consumes tokens in that order.
    """
    structure = p2p_structure(v_tT, key, cfg)
    out = auxiliary_losses(pred, v_t, v_tT, x_t, x_tT, lang, lang_mask, cfg, structure=structure)
    return {**out, **structure}
