"""Mutual-neighbourhood graph and contrastive loss, paper Eqs. (pos_set), (contrastive_loss)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from leevla_jax.losses._checks import check_array, check_same_shape
from leevla_jax.losses.similarity import cosine_matrix


def _top_neighbors(sim, count: int):
    """Indices [N, count] of the `count` largest sim[i, ℓ≠i], best first; ties go to the lower
    index (the order of a stable descending sort); NaN ranks as −inf. Needs count ≤ N − 1.

    `count` selection passes over the [N, N] matrix (row max over the untaken entries, the
    lowest index attaining it) instead of `lax.top_k`, which XLA:CPU lowers to a full stable
    sort of every row: ~10× faster at the paper shape, N = 512, count = 10 (docs/LOSSES.md).
    """
    n = sim.shape[0]
    col = jnp.arange(n)
    vals = jnp.where(jnp.isnan(sim), -jnp.inf, sim)

    def select_best(taken, _):
        candidates = jnp.where(taken, -jnp.inf, vals)
        best = jnp.max(candidates, axis=-1, keepdims=True)
        j = jnp.min(jnp.where((candidates == best) & ~taken, col, n), axis=-1)  # [N]
        return taken | (col == j[:, None]), j

    _, ranked = jax.lax.scan(select_best, jnp.eye(n, dtype=bool), None, length=count)
    return ranked.T  # [N, count]


def mutual_neighbors(sim, k: int = 10, m: int = 5):
    """Second-order mutual k-NN graph (SPEC §2). sim: [N, N] -> bool[N, N].

    G1_i = top-k of sim[i, ℓ≠i]; G2_i = ∪_{j∈G1_i} top-m of sim[j, r≠j];
    Nb_i = (G1_i ∪ G2_i) \\ {i}; result[i, j] = j ∈ Nb_i and i ∈ Nb_j.
    Built by gathering the top-m lists of the top-k neighbours ([N, k, m] indices), never an
    N×N×N product. When N − 1 < k (or < m) the lists hold all N − 1 other tokens; N ≤ 1 gives an
    empty graph. The result is symmetric with a False diagonal.
    """
    check_array("sim", sim, 2)
    n = sim.shape[0]
    if sim.shape[1] != n:
        raise ValueError(f"sim: expected a square matrix, got shape {tuple(sim.shape)}")
    if not (isinstance(k, int) and k >= 1 and isinstance(m, int) and m >= 0):
        raise ValueError(f"k must be an int >= 1 and m an int >= 0, got k={k!r}, m={m!r}")
    if n <= 1:
        return jnp.zeros((n, n), bool)
    sim = jax.lax.stop_gradient(sim)
    k_eff, m_eff = min(k, n - 1), min(m, n - 1)
    # One top-max(k, m) pass serves both lists: top-m is a prefix of top-k (same tie order).
    ranked = _top_neighbors(sim, max(k_eff, m_eff))
    first = ranked[:, :k_eff]  # [N, k]
    rows = jnp.arange(n)[:, None]
    adjacency = jnp.zeros((n, n), bool).at[rows, first].set(True)
    if m_eff > 0:
        second = ranked[:, :m_eff][first].reshape(n, k_eff * m_eff)  # [N, k·m]
        adjacency = adjacency.at[rows, second].set(True)
    adjacency = adjacency & ~jnp.eye(n, dtype=bool)
    return adjacency & adjacency.T


def mc_loss(pred, target, k: int = 10, m: int = 5, tau_c: float = 0.1, *, logits: str = "pred"):
    """Mutual-neighbourhood contrastive loss (paper Eq. contrastive_loss; SPEC §2).

    pred, target: [N, D]. Positives P = mutual_neighbors(cos-sim of stop_gradient(target)).
    logits="pred" (default): s_ij = cos(pred_i, pred_j)/τ_c; logits="pred_target":
    s_ij = cos(pred_i, target_j)/τ_c. L_i = −(1/|P_i|) Σ_{j∈P_i} [s_ij − logsumexp_{ℓ≠i} s_iℓ];
    the loss is the mean of L_i over anchors with |P_i| > 0, and 0.0 when no anchor has one.
    """
    check_array("pred", pred, 2)
    check_same_shape("pred", pred, "target", target)
    if logits not in ("pred", "pred_target"):
        raise ValueError(f"logits must be 'pred' or 'pred_target', got {logits!r}")
    if not tau_c > 0:
        raise ValueError(f"tau_c must be > 0, got {tau_c}")
    n = pred.shape[0]
    if n <= 1:
        return jnp.zeros((), jnp.float32) + 0.0 * jnp.sum(pred)
    target = jax.lax.stop_gradient(target)
    positives = mutual_neighbors(cosine_matrix(target), k, m)
    s = (cosine_matrix(pred, target) if logits == "pred_target" else cosine_matrix(pred)) / tau_c
    diagonal = jnp.eye(n, dtype=bool)
    lse = jax.nn.logsumexp(jnp.where(diagonal, -jnp.inf, s), axis=-1)  # [N]
    num_pos = jnp.sum(positives, axis=-1)
    pos_logit_sum = jnp.sum(jnp.where(positives, s, 0.0), axis=-1)
    per_anchor = -(pos_logit_sum - num_pos * lse) / jnp.maximum(num_pos, 1)
    has_pos = num_pos > 0
    return jnp.sum(jnp.where(has_pos, per_anchor, 0.0)) / jnp.maximum(jnp.sum(has_pos), 1)
