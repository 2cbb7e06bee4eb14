"""The loss library against independent plain-loop NumPy implementations (float64), sklearn,
finite differences and property tests. Shapes are fixed per test so compiles are shared."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from jax.test_util import check_grads

from leevla_jax import losses

RTOL = 2e-5
ATOL = 2e-5
N, D = 24, 6


# ----------------------------------------------------------------------------- NumPy references


def np_cosine(a, b):
    out = np.zeros(a.shape[0])
    for i in range(a.shape[0]):
        na = max(math.sqrt(sum(float(v) ** 2 for v in a[i])), 1e-8)
        nb = max(math.sqrt(sum(float(v) ** 2 for v in b[i])), 1e-8)
        out[i] = sum(float(x) * float(y) for x, y in zip(a[i], b[i])) / (na * nb)
    return out


def np_cos_matrix(a, b):
    return np.array(
        [[np_cosine(a[i : i + 1], b[j : j + 1])[0] for j in range(len(b))] for i in range(len(a))]
    )


def np_seeding(x, uniforms):
    x = np.asarray(x, np.float32)
    n = len(x)
    d2_to = lambda c: np.array([np.sum((x[i] - x[c]) ** 2, dtype=np.float32) for i in range(n)])
    chosen = [min(int(uniforms[0, 0] * n), n - 1)]
    min_d2 = d2_to(chosen[0])
    for row in uniforms[1:]:
        total = np.cumsum(min_d2, dtype=np.float32)
        best = None
        for u in row:
            if total[-1] > 0:
                target = np.float32(u) * total[-1]
                idx = next((i for i in range(n) if total[i] > target), n - 1)
            else:
                idx = min(int(row[0] * n), n - 1)
            cand = np.minimum(min_d2, d2_to(idx))
            if best is None or cand.sum() < best[1].sum():
                best = (idx, cand)
        chosen.append(best[0])
        min_d2 = best[1]
    return x[chosen].astype(np.float64), chosen


def np_assign(x, c):
    out = []
    for i in range(len(x)):
        d = [float(np.sum((x[i] - c[l]) ** 2)) for l in range(len(c))]
        out.append(int(np.argmin(d)))  # first minimum: lower index wins ties
    return np.array(out)


def np_lloyd(x, c, iters):
    x = np.asarray(x, np.float64)
    c = np.array(c, np.float64)
    for _ in range(iters):
        a = np_assign(x, c)
        for l in range(len(c)):
            members = [x[i] for i in range(len(x)) if a[i] == l]
            if members:
                c[l] = np.mean(members, axis=0)
    return np_assign(x, c), c


def np_p2p_order(x, assign, centroids):
    counts = {l: int(np.sum(assign == l)) for l in range(len(centroids))}
    key = lambda i: (
        -counts[assign[i]],
        assign[i],
        math.sqrt(
            sum((float(x[i, d]) - float(centroids[assign[i], d])) ** 2 for d in range(x.shape[1]))
        ),
        i,
    )
    return np.array(sorted(range(len(x)), key=key))


def np_p2p_loss(pred, target, assign, beta, alpha):
    cos = np_cosine(pred, target)
    clusters = sorted(set(assign.tolist()))
    total = 0.0
    for l in clusters:
        members = [j for j in range(len(pred)) if assign[j] == l]
        total += sum((alpha + beta[j]) * (1 - cos[j]) for j in members) / len(members)
    return total / len(clusters)


def np_topk(row, k, self_index):
    candidates = [j for j in range(len(row)) if j != self_index]
    candidates.sort(key=lambda j: (-row[j], j))  # ties to the lower index
    return candidates[:k]


def np_mutual_neighbors(sim, k, m):
    n = len(sim)
    nb = []
    for i in range(n):
        g1 = np_topk(sim[i], k, i)
        g2 = set()
        for j in g1:
            g2 |= set(np_topk(sim[j], m, j))
        nb.append((set(g1) | g2) - {i})
    return np.array([[j in nb[i] and i in nb[j] for j in range(n)] for i in range(n)])


def np_mc_loss(pred, target, k, m, tau_c, logits="pred"):
    pos = np_mutual_neighbors(np_cos_matrix(target, target), k, m)
    other = target if logits == "pred_target" else pred
    s = np_cos_matrix(pred, other) / tau_c
    per_anchor = []
    for i in range(len(pred)):
        p = [j for j in range(len(pred)) if pos[i, j]]
        if not p:
            continue
        lse = math.log(sum(math.exp(s[i, l]) for l in range(len(pred)) if l != i))
        per_anchor.append(-sum(s[i, j] - lse for j in p) / len(p))
    return float(np.mean(per_anchor)) if per_anchor else 0.0


def np_relevance(x, c, mask):
    out = []
    for i in range(len(x)):
        xi = x[i] / max(np.linalg.norm(x[i]), 1e-12)
        vals = [
            float(xi @ (c[j] / max(np.linalg.norm(c[j]), 1e-12))) for j in range(len(c)) if mask[j]
        ]
        out.append(max(vals) if vals else 0.0)
    return np.array(out)


def np_sdg(r_t, r_tT, tau, delta, tau_gain=None):
    tau_gain = tau if tau_gain is None else tau_gain
    drift = [min(max((b - a) / tau, -delta), delta) for a, b in zip(r_t, r_tT)]
    lo, hi = min(drift), max(drift)
    scaled = [2 * (d - lo) / (hi - lo) - 1 if hi - lo > 1e-12 else 0.0 for d in drift]
    return np.array([math.exp(s / tau_gain) for s in scaled])


def np_action_l1(pred, target, mask=None):
    steps = [t for t in range(len(pred)) if mask is None or mask[t]]
    if not steps:
        return 0.0
    return sum(
        sum(abs(pred[t, f] - target[t, f]) for f in range(pred.shape[1])) for t in steps
    ) / len(steps)


# ----------------------------------------------------------------------------- fixtures


def rand(seed, *shape):
    return np.random.default_rng(seed).normal(size=shape).astype(np.float32)


def blobs(seed, n_per, centers, scale):
    rng = np.random.default_rng(seed)
    x = np.concatenate([c + scale * rng.normal(size=(n_per, len(c))) for c in centers])
    labels = np.repeat(np.arange(len(centers)), n_per)
    perm = rng.permutation(len(x))
    return x[perm].astype(np.float32), labels[perm]


kmeans_jit = jax.jit(losses.kmeans, static_argnames=("num_clusters", "iters", "local_trials"))
mutual_jit = jax.jit(losses.mutual_neighbors, static_argnames=("k", "m"))
mc_jit = jax.jit(losses.mc_loss, static_argnames=("k", "m", "tau_c", "logits"))
p2p_jit = jax.jit(losses.p2p_loss)


# ----------------------------------------------------------------------------- cosine


def test_cosine_matches_loop_and_zero_vectors():
    a, b = rand(0, N, D), rand(1, N, D)
    a[3] = 0.0
    b[5] = 0.0
    got = np.asarray(losses.cosine(a, b))
    np.testing.assert_allclose(got, np_cosine(a, b), rtol=RTOL, atol=ATOL)
    assert got[3] == 0.0 and got[5] == 0.0


# ----------------------------------------------------------------------------- k-means


@pytest.mark.parametrize("num_clusters", [1, 5])
def test_kmeans_matches_numpy_lloyd_from_same_seeding(num_clusters):
    x = rand(2, N, D)
    key = jax.random.PRNGKey(3)
    uniforms = np.asarray(losses.kmeans_seeding_uniforms(key, num_clusters))
    init, chosen = np_seeding(x, uniforms)
    np.testing.assert_allclose(
        np.asarray(losses.kmeans_plus_plus_init(x, uniforms)), init, rtol=1e-6
    )
    assert len(set(chosen)) == num_clusters  # distinct points get distinct seeds
    ref_assign, ref_centroids = np_lloyd(x, init, 10)
    assign, centroids = kmeans_jit(x, num_clusters, key, iters=10)
    np.testing.assert_array_equal(np.asarray(assign), ref_assign)
    np.testing.assert_allclose(np.asarray(centroids), ref_centroids, rtol=1e-4, atol=1e-5)
    assert assign.dtype == jnp.int32 and centroids.dtype == jnp.float32


def _same_partition(a, b):
    """True when label arrays a and b describe the same partition (up to renaming)."""
    pairs = set(zip(a.tolist(), b.tolist()))
    return len(pairs) == len(set(a.tolist())) == len(set(b.tolist()))


def test_kmeans_recovers_well_separated_blobs():
    centers = np.array([[10, 0, 0], [0, 10, 0], [0, 0, 10], [-10, 0, 0]], np.float32)
    x, labels = blobs(4, 16, centers, 0.3)
    for seed in range(3):
        assign, _ = kmeans_jit(x, 4, jax.random.PRNGKey(seed), iters=10)
        assert _same_partition(np.asarray(assign), labels)


def test_kmeans_inertia_close_to_sklearn():
    """Unclustered data: many shallow local optima. Mean inertia over 32 seeds each (one run,
    same iterations) within 1% of scikit-learn's greedy k-means++ + Lloyd."""
    from sklearn.cluster import KMeans

    x = np.random.default_rng(5).uniform(size=(256, 8)).astype(np.float32)
    batched = jax.jit(jax.vmap(lambda key: losses.kmeans(x, 16, key, iters=10)))
    assign, centroids = map(np.asarray, batched(jax.random.split(jax.random.PRNGKey(1), 32)))
    ours = np.mean([np.sum((x - c[a]) ** 2) for a, c in zip(assign, centroids)])
    theirs = np.mean(
        [KMeans(16, n_init=1, max_iter=10, random_state=s).fit(x).inertia_ for s in range(32)]
    )
    assert ours <= 1.01 * theirs, (ours, theirs)


def test_kmeans_degenerate_duplicates_and_too_few_points():
    x = np.repeat(rand(7, 3, D), 4, axis=0)  # 12 points, 3 distinct
    assign, centroids = kmeans_jit(x, 5, jax.random.PRNGKey(0), iters=10)
    assign, centroids = np.asarray(assign), np.asarray(centroids)
    assert np.all(np.isfinite(centroids))
    assert len(set(assign.tolist())) == 3  # surplus clusters stay empty
    np.testing.assert_allclose(centroids[assign], x, atol=1e-5)  # duplicates sit on their centroid
    few = rand(8, 3, D)  # L > N
    a2, c2 = kmeans_jit(few, 5, jax.random.PRNGKey(1), iters=10)
    assert np.all(np.isfinite(np.asarray(c2))) and sorted(set(np.asarray(a2).tolist())) == sorted(
        set(np.asarray(a2).tolist())
    )
    np.testing.assert_allclose(np.asarray(c2)[np.asarray(a2)], few, atol=1e-5)
    zeros = np.zeros((6, D), np.float32)
    a3, c3 = kmeans_jit(zeros, 3, jax.random.PRNGKey(2), iters=3)
    assert np.all(np.asarray(a3) == 0) and np.all(np.asarray(c3) == 0)


def test_kmeans_empty_cluster_keeps_previous_centroid():
    x = np.array([[0.0], [0.1], [10.0]], np.float32)
    init = np.array([[0.0], [10.0], [100.0]], np.float32)  # the third centroid never wins
    assign, centroids = losses.lloyd(x, init, 3)
    np.testing.assert_array_equal(np.asarray(assign), [0, 0, 1])
    np.testing.assert_allclose(np.asarray(centroids), [[0.05], [10.0], [100.0]], rtol=1e-6)


# ----------------------------------------------------------------------------- P2P


def test_p2p_order_matches_loop_with_ties():
    x = rand(9, N, D)
    x[10] = x[4]  # duplicate points: distance ties broken by token index
    x[17] = x[4]
    assign, centroids = kmeans_jit(x, 4, jax.random.PRNGKey(2), iters=10)  # sizes 5, 7, 7, 5
    assign, centroids = np.asarray(assign), np.asarray(centroids)
    # A 2-member cluster's members are equidistant from their mean: a tie that float rounding
    # decides. Keep the data free of those so the comparison is about the rule.
    assert 2 not in np.bincount(assign).tolist()
    perm = np.asarray(losses.p2p_order(x, assign, centroids))
    np.testing.assert_array_equal(perm, np_p2p_order(x, assign, centroids))
    assert sorted(perm.tolist()) == list(range(N))
    # cluster-size ties go to the lower cluster index
    tie_assign = np.array([1, 1, 0, 0, 2], np.int32)
    xs = rand(10, 5, 2)
    cs = np.stack([xs[tie_assign == l].mean(0) for l in range(3)])
    np.testing.assert_array_equal(
        np.asarray(losses.p2p_order(xs, tie_assign, cs)), np_p2p_order(xs, tie_assign, cs)
    )


@pytest.mark.parametrize("alpha", [1.0, 0.0])
def test_p2p_loss_matches_loop(alpha):
    pred, target = rand(11, N, D), rand(12, N, D)
    assign = np.random.default_rng(13).integers(0, 7, N).astype(np.int32)
    assign[assign == 3] = 4  # an empty cluster index in the middle
    beta = np.random.default_rng(14).uniform(0.5, 1.0, N).astype(np.float32)
    got = float(p2p_jit(pred, target, assign, beta, alpha))
    np.testing.assert_allclose(got, np_p2p_loss(pred, target, assign, beta, alpha), rtol=RTOL)


# ----------------------------------------------------------------------------- mutual k-NN + MC


@pytest.mark.parametrize("k,m", [(4, 2), (10, 5)])
def test_mutual_neighbors_matches_loop(k, m):
    x = rand(15, N, D)
    sim = np_cos_matrix(x, x).astype(np.float32)
    np.testing.assert_array_equal(
        np.asarray(mutual_jit(sim, k=k, m=m)), np_mutual_neighbors(sim, k, m)
    )


def test_mutual_neighbors_with_ties_and_small_n():
    sim = np.ones((6, 6), np.float32)  # every similarity ties: lower indices win
    np.testing.assert_array_equal(
        np.asarray(losses.mutual_neighbors(sim, 2, 1)), np_mutual_neighbors(sim, 2, 1)
    )
    small = rand(16, 4, D)  # N <= k: every other token is a neighbour
    s = np_cos_matrix(small, small).astype(np.float32)
    got = np.asarray(losses.mutual_neighbors(s, 10, 5))
    np.testing.assert_array_equal(got, ~np.eye(4, dtype=bool))
    assert losses.mutual_neighbors(np.ones((1, 1), np.float32)).shape == (1, 1)


def test_neighbour_ranking_with_ties_inf_and_nan():
    """The selection passes rank like a stable descending sort (ties -> lower index), NaN as
    -inf, and never pick an index twice even when a row is mostly -inf/NaN."""
    from leevla_jax.losses.contrastive import _top_neighbors

    sim = np.round(rand(19, 12, 12), 1).astype(np.float32)  # many exact ties
    sim[0, 3:] = -np.inf
    sim[1, 2:] = np.nan
    sim[2, :] = sim[2, 5]
    got = np.asarray(jax.jit(_top_neighbors, static_argnums=1)(sim, 11))
    want_rows = np.where(np.isnan(sim), -np.inf, sim)
    for i in range(12):
        assert list(got[i]) == np_topk(want_rows[i], 11, i), i
    np.testing.assert_array_equal(
        np.asarray(losses.mutual_neighbors(sim, 3, 2)), np_mutual_neighbors(want_rows, 3, 2)
    )


@pytest.mark.parametrize("logits", ["pred", "pred_target"])
def test_mc_loss_matches_loop(logits):
    pred, target = rand(17, N, D), rand(18, N, D)
    got = float(mc_jit(pred, target, k=4, m=2, tau_c=0.1, logits=logits))
    np.testing.assert_allclose(got, np_mc_loss(pred, target, 4, 2, 0.1, logits), rtol=1e-4)


def test_mc_loss_edge_cases_finite():
    pred = rand(19, 4, D)
    # N <= k, zero vectors and duplicates: finite and equal to the loop
    target = np.zeros((4, D), np.float32)
    got = float(losses.mc_loss(pred, target, 10, 5, 0.1))
    assert math.isfinite(got)
    np.testing.assert_allclose(got, np_mc_loss(pred, target, 10, 5, 0.1), rtol=1e-4)
    # k=1, m=0 on two far clusters with an odd one out: some anchors have no mutual neighbour
    t = np.array([[1, 0], [1, 0.01], [0, 1], [-1, -1]], np.float32)
    p = rand(20, 4, 2)
    np.testing.assert_allclose(
        float(losses.mc_loss(p, t, 1, 0, 0.1)), np_mc_loss(p, t, 1, 0, 0.1), rtol=1e-4
    )
    assert float(losses.mc_loss(pred[:1], target[:1])) == 0.0  # one token: no pair at all


# ----------------------------------------------------------------------------- DGDP


def test_dpp_relevance_sdg_dgdp_match_loops():
    v_t, v_tT = rand(21, N, D), rand(22, N, D)
    theta = np.asarray(losses.dpp_scores(v_t, v_tT))
    np.testing.assert_allclose(theta, 1 - np_cosine(v_t, v_tT), rtol=RTOL, atol=ATOL)
    x, c = rand(23, N, 5), rand(24, 7, 5)
    mask = np.array([1, 1, 0, 1, 0, 1, 1], bool)
    r = np.asarray(losses.instruction_relevance(x, c, mask))
    np.testing.assert_allclose(r, np_relevance(x, c, mask), rtol=RTOL, atol=ATOL)
    r2 = np.asarray(losses.instruction_relevance(rand(25, N, 5), c, mask))
    for tau, delta, tau_gain in [(1.0, 0.25, None), (0.5, 0.1, 2.0)]:
        omega = np.asarray(losses.sdg_factor(r, r2, tau, delta, tau_gain))
        np.testing.assert_allclose(omega, np_sdg(r, r2, tau, delta, tau_gain), rtol=RTOL)
    beta = np.asarray(losses.dgdp_weights(theta, omega))
    np.testing.assert_allclose(beta, 1 / (1 + np.exp(-omega * theta)), rtol=RTOL)


def test_dgdp_edge_cases():
    c = rand(26, 3, 5)
    x = rand(27, N, 5)
    x[0] = 0.0  # zero vector: relevance 0, finite
    none = np.zeros(3, bool)
    r = np.asarray(losses.instruction_relevance(x, c, none))
    np.testing.assert_array_equal(r, 0.0)  # fully masked instruction: r = 0 (documented)
    r_some = np.asarray(losses.instruction_relevance(x, c, np.ones(3, bool)))
    assert r_some[0] == 0.0 and np.all(np.isfinite(r_some))
    flat = np.asarray(losses.sdg_factor(np.full(N, 0.3), np.full(N, 0.7)))  # all-equal drift
    np.testing.assert_array_equal(flat, 1.0)
    zero = np.zeros((N, D), np.float32)
    theta = np.asarray(losses.dpp_scores(zero, rand(28, N, D)))
    np.testing.assert_array_equal(theta, 1.0)  # cos with a zero vector is 0


# ----------------------------------------------------------------------------- action L1


def test_action_l1_matches_loop():
    pred, target = rand(29, 8, 7), rand(30, 8, 7)
    mask = np.array([1, 1, 1, 0, 1, 0, 0, 1], bool)
    np.testing.assert_allclose(
        float(losses.action_l1(pred, target)), np_action_l1(pred, target), rtol=RTOL
    )
    np.testing.assert_allclose(
        float(losses.action_l1(pred, target, mask)), np_action_l1(pred, target, mask), rtol=RTOL
    )
    assert float(losses.action_l1(pred, target, np.zeros(8, bool))) == 0.0


# ----------------------------------------------------------------------------- gradients


def test_gradients_finite_and_match_finite_differences():
    pred, target = rand(31, 8, 4), rand(32, 8, 4)
    assign = np.array([0, 0, 1, 1, 1, 2, 2, 0], np.int32)
    beta = np.full(8, 0.7, np.float32)
    with jax.enable_x64(True):
        p64, t64 = jnp.asarray(pred, jnp.float64), jnp.asarray(target, jnp.float64)
        fns = {
            "p2p": lambda p: losses.p2p_loss(
                p, t64, jnp.asarray(assign), jnp.asarray(beta, jnp.float64)
            ),
            "mc": lambda p: losses.mc_loss(p, t64, 3, 2, 0.5),
            "mc_pt": lambda p: losses.mc_loss(p, t64, 3, 2, 0.5, logits="pred_target"),
            "dpp": lambda p: jnp.sum(losses.dpp_scores(p, t64)),
            "l1": lambda p: losses.action_l1(p, t64 + 0.5),
        }
        for name, fn in fns.items():
            grad = jax.grad(fn)(p64)
            assert np.all(np.isfinite(np.asarray(grad))), name
            check_grads(fn, (p64,), order=1, modes=["rev"], eps=1e-6, atol=1e-6, rtol=1e-6)
    zero = jnp.zeros((8, 4))
    for fn in (
        lambda p: losses.mc_loss(p, jnp.asarray(target)),
        lambda p: losses.p2p_loss(p, jnp.asarray(target), assign, beta),
    ):
        assert np.all(np.isfinite(np.asarray(jax.grad(fn)(zero))))  # zero predictions: finite


def test_stop_gradients_where_spec_says():
    pred, target = jnp.asarray(rand(33, 8, 4)), jnp.asarray(rand(34, 8, 4))
    assign = jnp.array([0, 0, 1, 1, 1, 2, 2, 0], jnp.int32)
    g_target = jax.grad(lambda t: losses.mc_loss(pred, t, 3, 2))(target)
    np.testing.assert_array_equal(np.asarray(g_target), 0.0)
    g_beta = jax.grad(lambda b: losses.p2p_loss(pred, target, assign, b))(jnp.full(8, 0.6))
    np.testing.assert_array_equal(np.asarray(g_beta), 0.0)
    g_theta = jax.grad(lambda th: jnp.sum(losses.dgdp_weights(th, jnp.ones(8))))(jnp.ones(8))
    np.testing.assert_array_equal(np.asarray(g_theta), 0.0)


# ----------------------------------------------------------------------------- properties

floats = st.floats(-3, 3, allow_nan=False, width=32)
matrix = st.lists(floats, min_size=N * D, max_size=N * D).map(
    lambda v: np.array(v, np.float32).reshape(N, D)
)
permutation = st.permutations(list(range(N))).map(np.array)


@settings(max_examples=15, deadline=None)
@given(matrix, matrix, permutation)
def test_property_permutation(pred, target, perm):
    theta = np.asarray(losses.dpp_scores(pred, target))
    np.testing.assert_allclose(
        np.asarray(losses.dpp_scores(pred[perm], target[perm])), theta[perm], rtol=1e-5, atol=1e-5
    )
    assign = (np.arange(N) % 5).astype(np.int32)
    beta = np.asarray(losses.dgdp_weights(theta, np.ones(N, np.float32)))
    assert np.all(beta >= 0.5) and np.all(beta < 1.0)
    base = float(p2p_jit(pred, target, assign, beta, 1.0))
    np.testing.assert_allclose(
        float(p2p_jit(pred[perm], target[perm], assign[perm], beta[perm], 1.0)),
        base,
        rtol=1e-4,
        atol=1e-6,
    )


@settings(max_examples=15, deadline=None)
@given(matrix, permutation)
def test_property_mutual_neighbors(x, perm):
    # distinct, generic similarities so that no tie makes the index order matter
    x = x + np.random.default_rng(0).normal(scale=1e-2, size=x.shape).astype(np.float32)
    sim = np.asarray(losses.cosine_matrix(x, x))
    graph = np.asarray(mutual_jit(sim, k=4, m=2))
    assert np.array_equal(graph, graph.T) and not graph.diagonal().any()
    if len(np.unique(np.round(sim[~np.eye(N, dtype=bool)], 6))) == N * (N - 1) // 2:
        np.testing.assert_array_equal(
            np.asarray(mutual_jit(sim[perm][:, perm], k=4, m=2)), graph[perm][:, perm]
        )


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.floats(-1, 1, width=32), min_size=N, max_size=N),
    st.lists(st.floats(-1, 1, width=32), min_size=N, max_size=N),
    st.floats(0.05, 4.0),
    st.floats(0.01, 1.0),
)
def test_property_sdg_range(r_t, r_tT, tau, delta):
    omega = np.asarray(
        losses.sdg_factor(np.array(r_t, np.float32), np.array(r_tT, np.float32), tau, delta)
    )
    assert np.all(np.isfinite(omega))
    assert np.all(omega >= np.exp(-1 / tau) * (1 - 1e-5)) and np.all(
        omega <= np.exp(1 / tau) * (1 + 1e-5)
    )
    theta = np.linspace(0, 2, N).astype(np.float32)
    beta = np.asarray(losses.dgdp_weights(theta, omega.astype(np.float32)))
    assert np.all(beta >= 0.5) and np.all(beta <= 1.0)


# ----------------------------------------------------------------------------- bad input


def test_bad_input_names_the_argument():
    x = rand(35, N, D)
    with pytest.raises(ValueError, match="target"):
        losses.p2p_loss(x, x[:, :3], np.zeros(N, np.int32), np.zeros(N, np.float32))
    with pytest.raises(TypeError, match="assign"):
        losses.p2p_loss(x, x, np.zeros(N, np.float32), np.zeros(N, np.float32))
    with pytest.raises(ValueError, match="beta"):
        losses.p2p_loss(x, x, np.zeros(N, np.int32), np.zeros(N - 1, np.float32))
    with pytest.raises(ValueError, match="sim"):
        losses.mutual_neighbors(x)
    with pytest.raises(TypeError, match="c_mask"):
        losses.instruction_relevance(x, x, np.ones(N, np.float32))
    with pytest.raises(ValueError, match="c"):
        losses.instruction_relevance(x, x[:, :2], np.ones(N, bool))
    with pytest.raises(ValueError, match="x"):
        losses.kmeans(x[0], 3, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="num_clusters"):
        losses.kmeans(x, 0, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="mask"):
        losses.action_l1(x[:8, :7], x[:8, :7], np.ones(3, bool))
    with pytest.raises(ValueError, match="tau"):
        losses.sdg_factor(x[:, 0], x[:, 1], tau=0.0)
    with pytest.raises(ValueError, match="use_sdg"):
        losses.AuxLossConfig(use_dpp=False, use_sdg=True)


# ----------------------------------------------------------------------------- batched entry

B = 2


@pytest.fixture(scope="module")
def batch_inputs():
    v_t, v_tT = rand(40, B, N, D), rand(41, B, N, D)
    pred = v_tT + 0.3 * rand(42, B, N, D)
    x_t, x_tT, lang = rand(43, B, N, 5), rand(44, B, N, 5), rand(45, B, 7, 5)
    lang_mask = np.ones((B, 7), bool)
    lang_mask[1, 4:] = False
    return pred, v_t, v_tT, x_t, x_tT, lang, lang_mask


def np_batch_reference(inputs, structure, cfg):
    pred, v_t, v_tT, x_t, x_tT, lang, lang_mask = inputs
    p2p, mc, betas = [], [], []
    for b in range(B):
        theta = 1 - np_cosine(v_t[b], v_tT[b])
        if cfg.use_sdg:
            omega = np_sdg(
                np_relevance(x_t[b], lang[b], lang_mask[b]),
                np_relevance(x_tT[b], lang[b], lang_mask[b]),
                cfg.tau,
                cfg.delta,
            )
        else:
            omega = np.ones(N)
        beta = 1 / (1 + np.exp(-omega * theta)) if cfg.use_dpp else np.zeros(N)
        alpha = cfg.alpha if cfg.use_alpha else 0.0
        p2p.append(np_p2p_loss(pred[b], v_tT[b], structure["assign"][b], beta, alpha))
        mc.append(np_mc_loss(pred[b], v_tT[b], cfg.k, cfg.m, cfg.tau_c))
        betas.append(beta)
    return np.mean(p2p), np.mean(mc), np.stack(betas)


@pytest.mark.parametrize(
    "switches",
    [
        {},
        {"use_sdg": False},
        {"use_sdg": False, "use_dpp": False},
        {"use_alpha": False},
        {"use_p2p": False, "use_mc": False, "reorder": False},
    ],
)
def test_auxiliary_losses_match_reference_and_switches(batch_inputs, switches):
    cfg = losses.AuxLossConfig(num_clusters=4, k=4, m=2, **switches)
    structure = {
        k: np.asarray(v)
        for k, v in losses.p2p_structure(batch_inputs[2], jax.random.PRNGKey(0), cfg).items()
    }
    for b in range(B):
        expected = (
            np_p2p_order(batch_inputs[2][b], structure["assign"][b], structure["centroids"][b])
            if cfg.reorder
            else np.arange(N)
        )
        np.testing.assert_array_equal(structure["perm"][b], expected)
    out = losses.auxiliary_losses(*batch_inputs, cfg, structure=structure)
    p2p, mc, beta = np_batch_reference(batch_inputs, structure, cfg)
    np.testing.assert_allclose(np.asarray(out["beta"]), beta, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(float(out["p2p"]), p2p if cfg.use_p2p else 0.0, rtol=1e-4)
    np.testing.assert_allclose(float(out["mc"]), mc if cfg.use_mc else 0.0, rtol=1e-4)


def test_sffg_dgdp_one_call_equals_two_step(batch_inputs):
    cfg = losses.AuxLossConfig(num_clusters=4, k=4, m=2)
    key = jax.random.PRNGKey(7)
    one = losses.sffg_dgdp(*batch_inputs, key, cfg)
    structure = losses.p2p_structure(batch_inputs[2], key, cfg)
    two = losses.auxiliary_losses(*batch_inputs, cfg, structure=structure)
    for name in ("p2p", "mc", "beta"):
        np.testing.assert_allclose(np.asarray(one[name]), np.asarray(two[name]), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(one["perm"]), np.asarray(structure["perm"]))
    grad = jax.grad(
        lambda p: (
            losses.sffg_dgdp(p, *batch_inputs[1:], key, cfg)["p2p"]
            + losses.sffg_dgdp(p, *batch_inputs[1:], key, cfg)["mc"]
        )
    )(batch_inputs[0])
    assert np.all(np.isfinite(np.asarray(grad))) and np.any(np.asarray(grad) != 0)
