"""Cosine similarity with the clamped-norm convention of torch.nn.functional.cosine_similarity."""

from __future__ import annotations

import jax
import jax.numpy as jnp

COSINE_EPS = 1e-8


def safe_norm(x, eps: float, axis: int = -1, keepdims: bool = False):
    """max(‖x‖, eps) along `axis`, with a finite gradient at x = 0.

    sqrt(max(Σx², eps²)) equals max(sqrt(Σx²), eps) exactly, but never differentiates sqrt at 0.
    """
    return jnp.sqrt(jnp.maximum(jnp.sum(x * x, axis=axis, keepdims=keepdims), eps * eps))


def normalize(x, eps: float = COSINE_EPS):
    """x / max(‖x‖, eps) over the last axis."""
    return x / safe_norm(x, eps, keepdims=True)


def cosine(a, b):
    """cos(a, b) = a·b / (max(‖a‖,1e-8)·max(‖b‖,1e-8)) over the last axis (SPEC §2).

    a, b: [..., D] (broadcastable). Returns [...]. A zero vector has cosine 0 with everything.
    """
    return jnp.sum(normalize(a) * normalize(b), axis=-1)


@jax.custom_vjp
def gram(a):
    """a @ aᵀ for a: [N, D] -> [N, N], with a one-matmul backward: d a = (G + Gᵀ) a.

    Plain autodiff of einsum(a, a) emits two N×N×D matmuls (one per operand); this halves the
    backward cost of the MC logits, the dominant term of MC's training cost.
    """
    return jnp.einsum("nd,md->nm", a, a)


def _gram_fwd(a):
    return gram(a), a


def _gram_bwd(a, g):
    return (jnp.einsum("nm,md->nd", g + g.T, a),)


gram.defvjp(_gram_fwd, _gram_bwd)


def cosine_matrix(a, b=None):
    """Pairwise cosine a: [N, D], b: [K, D] (default: b = a) -> [N, K], one N×K×D matmul.

    Computed as (a·bᵀ) / (max(‖a_i‖, 1e-8)·max(‖b_j‖, 1e-8)): scaling the matmul's output
    instead of normalizing its inputs lets XLA feed the matmul directly.
    """
    inv_a = 1.0 / safe_norm(a, COSINE_EPS)
    if b is None:
        return gram(a) * inv_a[:, None] * inv_a[None, :]
    inv_b = 1.0 / safe_norm(b, COSINE_EPS)
    return jnp.einsum("nd,md->nm", a, b) * inv_a[:, None] * inv_b[None, :]
