"""PyTorch mirror of the LEEVLA loss library, written from the text of SPEC §2 and docs/LOSSES.md
(not translated from the JAX code). It is the `--impl` the parity tests check against the golden
vectors (docs/parity.md); a PyTorch LEEVLA can start from it.

One sample per call, like SPEC §2. The only signature difference: `kmeans` takes the seeding
`uniforms` f32[L, trials] stored in the golden vectors instead of a JAX key.
"""

from __future__ import annotations

import math

import torch

COSINE_EPS = 1e-8  # SPEC §2 cosine: max(‖a‖, 1e-8)·max(‖b‖, 1e-8)
RELEVANCE_EPS = 1e-12  # SPEC §2 instruction_relevance: x / max(‖x‖, 1e-12)
SPREAD_EPS = 1e-12  # SPEC §2 sdg_factor: Δ̃ = 0 where max Δ − min Δ ≤ 1e-12


def _norm(x, eps):
    return torch.linalg.vector_norm(x, dim=-1).clamp_min(eps)


def cosine(a, b):
    """a, b: [..., D] -> [...]."""
    return (a * b).sum(-1) / (_norm(a, COSINE_EPS) * _norm(b, COSINE_EPS))


def cosine_matrix(a, b):
    """a: [N, D], b: [K, D] -> [N, K] pairwise cosines."""
    return (a @ b.T) / (_norm(a, COSINE_EPS)[:, None] * _norm(b, COSINE_EPS)[None, :])


# --------------------------------------------------------------------------------------------
# k-means (greedy k-means++ from stored uniforms, then Lloyd) and the P2P order
# --------------------------------------------------------------------------------------------


def _sq_dist_to(x, point):
    return ((x - point) ** 2).sum(-1)


def kmeans_plus_plus(x, uniforms):
    """Greedy k-means++ driven by uniforms [L, trials] (docs/golden_format.md). -> [L, D]."""
    n = x.shape[0]
    num_clusters, trials = uniforms.shape

    def uniform_index(u):
        return min(int(math.floor(float(u) * n)), n - 1)

    first = uniform_index(uniforms[0, 0])
    chosen = [x[first]]
    min_d2 = _sq_dist_to(x, x[first])
    for l in range(1, num_clusters):
        cumulative = torch.cumsum(min_d2, 0)
        total = cumulative[-1]
        if total > 0:
            # first index whose cumulative D² exceeds u·ΣD² (probability ∝ D²)
            drawn = torch.searchsorted(cumulative, uniforms[l] * total, right=True)
            candidates = drawn.clamp_max(n - 1).tolist()
        else:  # every point sits on a chosen centroid: uniform fall-back draw
            candidates = [uniform_index(uniforms[l, 0])] * trials
        best, best_d2, best_pot = None, None, None
        for c in candidates:  # ties go to the earlier trial
            d2 = torch.minimum(min_d2, _sq_dist_to(x, x[c]))
            pot = d2.sum()
            if best_pot is None or pot < best_pot:
                best, best_d2, best_pot = c, d2, pot
        chosen.append(x[best])
        min_d2 = best_d2
    return torch.stack(chosen)


def _nearest(x, centroids):
    d2 = ((x[:, None, :] - centroids[None, :, :]) ** 2).sum(-1)  # [N, L]
    return torch.argmin(d2, dim=1)  # first minimum: ties -> lower cluster index


def kmeans(x, num_clusters, uniforms, *, iters=10):
    """x: [N, D], uniforms: [L, trials] -> (assign int[N], centroids f32[L, D])."""
    x = x.detach().float()
    if uniforms.shape[0] != num_clusters:
        raise ValueError(f"uniforms has {uniforms.shape[0]} rows, num_clusters is {num_clusters}")
    centroids = kmeans_plus_plus(x, uniforms.float())
    for _ in range(iters):
        assign = _nearest(x, centroids)
        counts = torch.bincount(assign, minlength=num_clusters).to(x.dtype)
        sums = torch.zeros_like(centroids).index_add_(0, assign, x)
        moved = sums / counts.clamp_min(1.0)[:, None]
        centroids = torch.where(counts[:, None] > 0, moved, centroids)  # empty: keep
    return _nearest(x, centroids), centroids


def p2p_order(x, assign, centroids):
    """Clusters by size descending (ties: lower cluster), members by distance to their centroid
    ascending (ties: lower token index). -> perm int[N]."""
    x = x.detach().float()
    assign = assign.long()
    counts = torch.bincount(assign, minlength=centroids.shape[0])
    dist = torch.sqrt(((x - centroids[assign]) ** 2).sum(-1))
    perm = torch.arange(x.shape[0])
    # Stable sorts from the least to the most significant key; token index is the last tie-break.
    for key in (dist, assign, -counts[assign]):
        order = torch.sort(key[perm], stable=True).indices
        perm = perm[order]
    return perm


def p2p_loss(pred, target, assign, beta, alpha=1.0):
    """(1/|C|) Σ_ℓ (1/|c_ℓ|) Σ_{j∈c_ℓ} (α + β_j)(1 − cos(pred_j, target_j)).
    target and β are stop-gradient (SPEC §2)."""
    assign = assign.long()
    err = (alpha + beta.detach()) * (1.0 - cosine(pred, target.detach()))
    num = int(assign.max()) + 1
    sums = torch.zeros(num, dtype=err.dtype).index_add(0, assign, err)
    counts = torch.bincount(assign, minlength=num)
    nonempty = counts > 0
    return (sums[nonempty] / counts[nonempty]).mean()


# --------------------------------------------------------------------------------------------
# Mutual k-NN graph and the MC loss
# --------------------------------------------------------------------------------------------


def _ranked_others(sim):
    """[N, N-1]: for each row i, the other tokens by similarity descending (ties: lower index)."""
    n = sim.shape[0]
    order = torch.sort(sim, dim=1, descending=True, stable=True).indices
    keep = order != torch.arange(n)[:, None]
    return order[keep].reshape(n, n - 1)


def mutual_neighbors(sim, k=10, m=5):
    """sim: [N, N] -> bool[N, N]; result[i, j] = j ∈ Nb_i and i ∈ Nb_j."""
    n = sim.shape[0]
    if n <= 1:
        return torch.zeros((n, n), dtype=torch.bool)
    ranked = _ranked_others(sim.detach())
    g1 = ranked[:, : min(k, n - 1)]  # [N, k']
    top_m = ranked[:, : min(m, n - 1)]  # [N, m']
    g2 = top_m[g1].reshape(n, -1)  # ∪_{j∈G1_i} top-m of row j
    nb = torch.zeros((n, n), dtype=torch.bool)
    rows = torch.arange(n)[:, None]
    nb[rows.expand_as(g1), g1] = True
    nb[rows.expand_as(g2), g2] = True
    nb.fill_diagonal_(False)
    return nb & nb.T


def mc_loss(pred, target, k=10, m=5, tau_c=0.1, *, logits="pred"):
    """Graph on the (stop-gradient) target; InfoNCE logits on the predictions."""
    target = target.detach()
    n = pred.shape[0]
    positives = mutual_neighbors(cosine_matrix(target, target), k, m)
    if logits == "pred":
        s = cosine_matrix(pred, pred) / tau_c
    elif logits == "pred_target":
        s = cosine_matrix(pred, target) / tau_c
    else:
        raise ValueError(f"logits must be 'pred' or 'pred_target', got {logits!r}")
    eye = torch.eye(n, dtype=torch.bool)
    lse = torch.logsumexp(s.masked_fill(eye, float("-inf")), dim=1)  # over ℓ ≠ i
    count = positives.sum(1)
    log_prob = torch.where(positives, s - lse[:, None], torch.zeros_like(s))
    per_anchor = -log_prob.sum(1) / count.clamp_min(1)
    has = count > 0
    if not bool(has.any()):
        return (pred * 0.0).sum()  # 0.0, still attached to pred
    return per_anchor[has].mean()


# --------------------------------------------------------------------------------------------
# DGDP (DPP scores, instruction relevance, SDG factor, weights) and the action loss
# --------------------------------------------------------------------------------------------


def dpp_scores(v_t, v_tT):
    """θ_i = 1 − cos(v_t,i, v_tT,i), clipped to [0, 2] (docs/LOSSES.md)."""
    return (1.0 - cosine(v_t, v_tT)).clamp(0.0, 2.0)


def instruction_relevance(x, c, c_mask):
    """r_i = max over valid j of ⟨x̃_i, c̃_j⟩; 0 when no token is valid."""
    xn = x / _norm(x, RELEVANCE_EPS)[:, None]
    cn = c / _norm(c, RELEVANCE_EPS)[:, None]
    sims = (xn @ cn.T).masked_fill(~c_mask.bool()[None, :], float("-inf"))
    if not bool(c_mask.any()):
        return torch.zeros(x.shape[0], dtype=x.dtype)
    return sims.max(dim=1).values


def sdg_factor(r_t, r_tT, tau=1.0, delta=0.25, tau_gain=None):
    tau_gain = tau if tau_gain is None else tau_gain
    drift = ((r_tT - r_t) / tau).clamp(-delta, delta)
    lo, hi = drift.min(), drift.max()
    spread = hi - lo
    if spread <= SPREAD_EPS:
        scaled = torch.zeros_like(drift)
    else:
        scaled = 2.0 * (drift - lo) / spread - 1.0
    return torch.exp(scaled / tau_gain)


def dgdp_weights(theta, omega):
    """β = sigmoid(ω·θ), stop-gradient."""
    return torch.sigmoid(omega * theta).detach()


def action_l1(pred, target, mask=None):
    """(1/T) Σ_t Σ_f |pred − target|; mean over valid steps with mask bool[T]; 0 if none."""
    per_step = (pred - target).abs().sum(-1)  # [T]
    if mask is None:
        return per_step.mean()
    mask = mask.bool()
    valid = mask.sum()
    if int(valid) == 0:
        return (per_step * 0.0).sum()
    return per_step[mask].sum() / valid
