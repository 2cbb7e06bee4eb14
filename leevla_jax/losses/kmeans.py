"""Joint k-means over the future patch features and the prototype-to-periphery order.

Paper Eq. (joint_kmeans) and Eq. (cluster_sort); SPEC §2.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from leevla_jax.losses._checks import check_array


def _check_clusters(num_clusters) -> None:
    if not isinstance(num_clusters, int) or num_clusters < 1:
        raise ValueError(f"num_clusters must be a positive int (static), got {num_clusters!r}")


def default_local_trials(num_clusters: int) -> int:
    """Candidates per greedy k-means++ step: 2 + floor(ln L), as scikit-learn and Arthur &
    Vassilvitskii's greedy variant use."""
    return 2 + int(math.log(num_clusters))


def kmeans_seeding_uniforms(key, num_clusters: int, local_trials: int | None = None):
    """The uniforms in [0, 1) that drive seeding: jax.random.uniform(key, (L, trials)).

    Exposed so that another implementation (the PyTorch mirror) reproduces the seeding exactly
    from the uniforms stored in the golden vectors.
    """
    trials = default_local_trials(num_clusters) if local_trials is None else local_trials
    return jax.random.uniform(key, (num_clusters, trials), jnp.float32)


def kmeans_plus_plus_init(x, uniforms):
    """Greedy k-means++ seeding driven by explicit uniforms. x: [N, D], uniforms: [L, trials].

    Centroid 0 is x[floor(u_00·N)]. For centroid l, each trial t draws the first index i with
    cumsum(D²)_i > u_lt·ΣD² (probability ∝ D², D²_i = squared distance of x_i to its nearest
    chosen centroid), and the candidate that leaves the smallest total potential Σ D² wins (ties:
    lower trial). When ΣD² = 0 (every point coincides with a chosen centroid: duplicates, or
    fewer distinct points than clusters) the draw falls back to uniform, x[floor(u_l0·N)], so the
    result stays finite; the duplicate centroid then loses every argmin tie and its cluster stays
    empty.
    """
    x = jnp.asarray(x, jnp.float32)
    uniforms = jnp.asarray(uniforms, jnp.float32)
    n = x.shape[0]
    num_clusters = uniforms.shape[0]

    def uniform_index(u):
        return jnp.minimum((u * n).astype(jnp.int32), n - 1)

    def d2_to(idx):  # exact differences, not the matmul expansion: a chosen point gets 0
        return jnp.sum((x - x[idx]) ** 2, axis=-1)

    first = uniform_index(uniforms[0, 0])
    centroids = jnp.zeros((num_clusters, x.shape[1]), jnp.float32).at[0].set(x[first])

    def body(l, carry):
        centroids, min_d2 = carry
        cumulative = jnp.cumsum(min_d2)
        total = cumulative[-1]
        drawn = jnp.searchsorted(cumulative, uniforms[l] * total, side="right")  # [trials]
        candidates = jnp.where(total > 0, jnp.minimum(drawn, n - 1), uniform_index(uniforms[l, 0]))
        new_d2 = jnp.minimum(min_d2[None, :], jax.vmap(d2_to)(candidates))  # [trials, N]
        best = jnp.argmin(jnp.sum(new_d2, axis=-1))
        return centroids.at[l].set(x[candidates[best]]), new_d2[best]

    centroids, _ = jax.lax.fori_loop(1, num_clusters, body, (centroids, d2_to(first)))
    return centroids


def squared_distances(x, centroids):
    """‖x_i − μ_l‖² for x: [N, D], centroids: [L, D] -> [N, L], as one N×L×D matmul."""
    x2 = jnp.sum(x * x, axis=-1, keepdims=True)
    c2 = jnp.sum(centroids * centroids, axis=-1)
    return jnp.maximum(x2 - 2.0 * x @ centroids.T + c2, 0.0)


def lloyd(x, centroids, iters: int):
    """`iters` Lloyd steps from `centroids`. Returns (assign i32[N], centroids f32[L, D]).

    Each step assigns every point to its nearest centroid (argmin ties -> lower index) and moves
    each centroid to the mean of its members; an empty cluster keeps its previous centroid. The
    returned assignment is recomputed against the returned centroids, so the two agree.
    """
    num_clusters = centroids.shape[0]
    x = x.astype(jnp.float32)

    def assign_to(c):
        return jnp.argmin(squared_distances(x, c), axis=-1).astype(jnp.int32)

    def step(c, _):
        onehot = jax.nn.one_hot(assign_to(c), num_clusters, dtype=jnp.float32)  # [N, L]
        counts = jnp.sum(onehot, axis=0)
        sums = onehot.T @ x
        c = jnp.where(counts[:, None] > 0, sums / jnp.maximum(counts, 1.0)[:, None], c)
        return c, None

    centroids, _ = jax.lax.scan(step, centroids, None, length=iters)
    return assign_to(centroids), centroids


def kmeans(x, num_clusters: int, key, *, iters: int = 10, local_trials: int | None = None):
    """k-means++ seeding from `key`, then `iters` Lloyd steps (SPEC §2, paper Eq. joint_kmeans).

    Seeding is greedy k-means++ (`local_trials` candidates per centroid, 2 + floor(ln L) by
    default, like scikit-learn); local_trials=1 is plain k-means++.

    x: [N, D] features of one sample (both views, N = 2·N_v). num_clusters (L) and iters are
    static. Returns (assign i32[N], centroids f32[L, D]). Degenerate inputs (duplicate points,
    fewer distinct points than L, L > N) are finite: surplus centroids duplicate a point and their
    clusters stay empty.
    """
    check_array("x", x, 2)
    _check_clusters(num_clusters)
    if not isinstance(iters, int) or iters < 0:
        raise ValueError(f"iters must be a non-negative int, got {iters!r}")
    x = jax.lax.stop_gradient(x)
    centroids = kmeans_plus_plus_init(x, kmeans_seeding_uniforms(key, num_clusters, local_trials))
    return lloyd(x, centroids, iters)


def p2p_order(x, assign, centroids):
    """Prototype-to-periphery token order (paper Eq. cluster_sort; SPEC §2). -> perm i32[N].

    Clusters by member count descending (ties: lower cluster index); inside a cluster, members by
    Euclidean distance to their centroid ascending (ties: lower token index). x: [N, D],
    assign: i32[N], centroids: [L, D].
    """
    check_array("x", x, 2)
    check_array("assign", assign, 1, kind="int", shape=(x.shape[0],))
    check_array("centroids", centroids, 2, shape=(None, x.shape[1]))
    x = jax.lax.stop_gradient(x).astype(jnp.float32)
    num_clusters = centroids.shape[0]
    counts = jnp.zeros((num_clusters,), jnp.int32).at[assign].add(1)
    dist = jnp.sqrt(jnp.sum((x - centroids[assign]) ** 2, axis=-1))
    # lexsort: last key is primary; it is stable, so equal keys keep the lower token index first.
    return jnp.lexsort((dist, assign, -counts[assign])).astype(jnp.int32)
