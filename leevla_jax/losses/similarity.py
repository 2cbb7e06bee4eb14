"""Cosine similarity with the clamped-norm convention of torch.nn.functional.cosine_similarity."""

from __future__ import annotations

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


def cosine_matrix(a, b):
    """Pairwise cosine: a: [N, D], b: [K, D] -> [N, K]; one N×K×D matmul."""
    return normalize(a) @ normalize(b).T
