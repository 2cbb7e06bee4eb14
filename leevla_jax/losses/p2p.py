"""Prototype-to-periphery forecasting loss, paper Eq. (obs_pred); SPEC §2."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from leevla_jax.losses._checks import check_array, check_same_shape
from leevla_jax.losses.similarity import cosine


def p2p_loss(pred, target, assign, beta, alpha: float = 1.0):
    """L_P2P = (1/|C|) Σ_{ℓ∈C} (1/|c_ℓ|) Σ_{j∈c_ℓ} (α + β_j)(1 − cos(pred_j, target_j)).

    pred, target: [N, D] in the same (raster) token order; assign: i32[N] cluster of each token;
    beta: [N] DGDP weights. C is the set of non-empty clusters. target and beta are
    stop-gradient. Each token's term is divided by its cluster's size and by |C|, so the sum
    needs no static cluster count: |C| = Σ_j 1/|c_{assign_j}|.
    """
    check_array("pred", pred, 2)
    check_same_shape("pred", pred, "target", target)
    n = pred.shape[0]
    check_array("assign", assign, 1, kind="int", shape=(n,))
    check_array("beta", beta, 1, shape=(n,))
    target = jax.lax.stop_gradient(target)
    beta = jax.lax.stop_gradient(beta)
    per_token = (alpha + beta) * (1.0 - cosine(pred, target))  # [N]
    cluster_size = jnp.sum(assign[:, None] == assign[None, :], axis=-1).astype(jnp.float32)
    num_nonempty = jnp.sum(1.0 / cluster_size)
    return jnp.sum(per_token / cluster_size) / num_nonempty
