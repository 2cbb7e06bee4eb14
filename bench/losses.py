"""Loss-library benchmark: the paper's complexity table (SPEC §10) side by side.

    python bench/losses.py [--shape paper|mini|both] [--repeats 10]

For P2P (k-means + order + loss), MC, DPP and SDG: median latency of forward and
forward+backward (w.r.t. the prediction; DPP/SDG are stop-gradient weights, forward only) and
XLA's compiled peak memory. In the same run: the two N×N×D similarity matmuls MC cannot avoid
(its floor) and scikit-learn's KMeans (one init, same iterations) on the same data.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench.common import compiled_peak_bytes, machine, time_call  # noqa: E402
from leevla_jax import fileio, losses  # noqa: E402

SHAPES = {
    # batch 8, N = 2×256 patches, d0 = 2176 (DINOv2-L + SigLIP), d = 896 (Qwen2.5-0.5B), M = 32
    "paper": dict(batch=8, n=512, d0=2176, d=896, m_tokens=32, k=10, m=5, clusters=16),
    # mini scale: 2×64 patches of 64×64 images (patch 8); widths of the mini model
    "mini": dict(batch=32, n=128, d0=128, d=128, m_tokens=48, k=10, m=5, clusters=16),
}
PAPER_COST = {
    "P2P": (0.237, 2.01),
    "MC": (0.652, 1200.91),
    "DPP": (0.726, 9.60),
    "SDG": (1.052, 22.68),
}


def make_inputs(s, seed=0):
    rng = np.random.default_rng(seed)
    f = lambda *shape: jnp.asarray(rng.normal(size=shape).astype(np.float32))
    v_t, v_tT = f(s["batch"], s["n"], s["d0"]), f(s["batch"], s["n"], s["d0"])
    pred = v_tT + 0.5 * f(s["batch"], s["n"], s["d0"])
    x_t, x_tT, lang = (
        f(s["batch"], s["n"], s["d"]),
        f(s["batch"], s["n"], s["d"]),
        f(s["batch"], s["m_tokens"], s["d"]),
    )
    lang_mask = jnp.ones((s["batch"], s["m_tokens"]), bool)
    return pred, v_t, v_tT, x_t, x_tT, lang, lang_mask


def bench_shape(name, s, repeats):
    pred, v_t, v_tT, x_t, x_tT, lang, lang_mask = make_inputs(s)
    cfg = losses.AuxLossConfig(num_clusters=s["clusters"], k=s["k"], m=s["m"])
    key = jax.random.PRNGKey(0)

    # Every input is an argument (closed-over arrays would be constant-folded by XLA).
    def p2p(p, v_t, v_tT, x_t, x_tT, lang, lang_mask, key):
        structure = losses.p2p_structure(v_tT, key, cfg)
        per = jax.vmap(losses.p2p_loss)(p, v_tT, structure["assign"], jnp.full(p.shape[:2], 0.75))
        return jnp.mean(per) + 0.0 * jnp.sum(structure["perm"])

    def mc(p, v_t, v_tT, x_t, x_tT, lang, lang_mask, key):
        return jnp.mean(jax.vmap(functools.partial(losses.mc_loss, k=s["k"], m=s["m"]))(p, v_tT))

    def dpp(p, v_t, v_tT, x_t, x_tT, lang, lang_mask, key):
        return jax.vmap(losses.dgdp_weights)(
            jax.vmap(losses.dpp_scores)(v_t, v_tT), jnp.ones(v_t.shape[:2])
        )

    def sdg(p, v_t, v_tT, x_t, x_tT, lang, lang_mask, key):
        rel = jax.vmap(losses.instruction_relevance)
        return jax.vmap(losses.sdg_factor)(rel(x_t, lang, lang_mask), rel(x_tT, lang, lang_mask))

    args = (pred, v_t, v_tT, x_t, x_tT, lang, lang_mask, key)
    rows = {}
    for label, fn, has_grad in (
        ("P2P", p2p, True),
        ("MC", mc, True),
        ("DPP", dpp, False),
        ("SDG", sdg, False),
    ):
        fwd = jax.jit(fn)
        row = {
            "forward": time_call(fwd, *args, repeats=repeats),
            "forward_peak_mb": compiled_peak_bytes(fwd, *args) / 2**20,
        }
        if has_grad:
            fb = jax.jit(jax.value_and_grad(fn))
            row["forward_backward"] = time_call(fb, *args, repeats=repeats)
            row["forward_backward_peak_mb"] = compiled_peak_bytes(fb, *args) / 2**20
        rows[label] = row

    floor = jax.jit(
        lambda a, b: (jnp.einsum("bnd,bmd->bnm", a, a), jnp.einsum("bnd,bmd->bnm", b, b))
    )
    rows["MC matmul floor"] = {"forward": time_call(floor, pred, v_tT, repeats=repeats)}

    km = jax.jit(jax.vmap(lambda x, k: losses.kmeans(x, s["clusters"], k, iters=10)))
    keys = jax.random.split(key, s["batch"])
    ours = time_call(km, v_tT, keys, repeats=repeats)
    from sklearn.cluster import KMeans

    data = np.asarray(v_tT)
    sk_times = []
    for r in range(max(3, repeats // 3)):
        start = time.perf_counter()
        for b in range(s["batch"]):
            KMeans(s["clusters"], n_init=1, max_iter=10, tol=0.0, random_state=r).fit(data[b])
        sk_times.append((time.perf_counter() - start) * 1e3)
    rows["k-means (ours, vmapped)"] = {"forward": ours}
    rows["k-means (scikit-learn, per sample)"] = {
        "forward": {
            "median_ms": float(np.median(sk_times)),
            "min_ms": min(sk_times),
            "max_ms": max(sk_times),
            "repeats": len(sk_times),
        }
    }
    ratios = {
        "mc_fwd_bwd_over_floor": rows["MC"]["forward_backward"]["median_ms"]
        / rows["MC matmul floor"]["forward"]["median_ms"],
        "mc_fwd_over_floor": rows["MC"]["forward"]["median_ms"]
        / rows["MC matmul floor"]["forward"]["median_ms"],
        "sklearn_over_ours_kmeans": rows["k-means (scikit-learn, per sample)"]["forward"][
            "median_ms"
        ]
        / ours["median_ms"],
    }
    return {"shape": s, "rows": rows, "ratios": ratios}


def fmt(t):
    return f"{t['median_ms']:.2f} ({t['min_ms']:.2f}–{t['max_ms']:.2f})"


def markdown(results) -> str:
    lines = []
    for name, res in results.items():
        s = res["shape"]
        lines.append(
            f"\n### `{name}` shape: batch {s['batch']}, N = {s['n']}, d0 = {s['d0']}, d = {s['d']}, "
            f"M = {s['m_tokens']}, K = {s['k']}, M_nb = {s['m']}, L = {s['clusters']}\n"
        )
        lines.append(
            "| component | forward ms | fwd+bwd ms | peak MB fwd / fwd+bwd | paper peak GB / ms |"
        )
        lines.append("|---|---|---|---|---|")
        for label, row in res["rows"].items():
            fb = (
                fmt(row["forward_backward"])
                if "forward_backward" in row
                else ("— (stop-gradient)" if label in ("DPP", "SDG") else "")
            )
            peak = (
                f"{row['forward_peak_mb']:.1f} / {row.get('forward_backward_peak_mb', float('nan')):.1f}"
                if "forward_peak_mb" in row
                else ""
            )
            paper = "{} / {}".format(*PAPER_COST[label]) if label in PAPER_COST else ""
            lines.append(f"| {label} | {fmt(row['forward'])} | {fb} | {peak} | {paper} |")
        r = res["ratios"]
        lines.append(
            f"\nMC fwd+bwd / matmul floor = **{r['mc_fwd_bwd_over_floor']:.2f}×** (target ≤ 1.5×); "
            f"MC fwd / floor = {r['mc_fwd_over_floor']:.2f}×; "
            f"scikit-learn KMeans / ours = **{r['sklearn_over_ours_kmeans']:.2f}×** (target > 1)."
        )
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--shape", choices=["paper", "mini", "both"], default="both")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--json", help="also write the raw results here")
    args = parser.parse_args(argv)
    names = ["paper", "mini"] if args.shape == "both" else [args.shape]
    results = {n: bench_shape(n, SHAPES[n], args.repeats) for n in names}
    print(f"machine: {machine()}")
    print(markdown(results))
    if args.json:
        fileio.write_json(args.json, results, sort_keys=False)
    return results


if __name__ == "__main__":
    main()
