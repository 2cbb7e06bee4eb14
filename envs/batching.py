"""Batching helpers: never hand MJX more than `MAX_VMAP` environments in one vmapped call.

SPEC §9: a `jit(vmap(mjx.step))` with the implicitfast integrator over 256 environments hung
forever on the 2-core CPU (futex waits in JAX's batched LAPACK kernels). The scene now avoids
LAPACK altogether (envs/scene.py, docs/ENVS.md), but batches are still split into chunks of at
most `MAX_VMAP` that run one after the other with `lax.map` inside the same jit (bounded
memory, and the configuration that was verified).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp

MAX_VMAP = 128


def chunked_vmap(fn: Callable, chunk: int = MAX_VMAP) -> Callable:
    """Like `jax.vmap(fn)` over the leading axis of every argument, but at most `chunk` at a time.

    The batch size B must be <= chunk or a multiple of it (ValueError otherwise)."""
    if chunk <= 0 or chunk > MAX_VMAP:
        raise ValueError(f"chunk must be in [1, {MAX_VMAP}], got {chunk}")
    vfn = jax.vmap(fn)

    def wrapped(*args):
        b = jax.tree_util.tree_leaves(args)[0].shape[0]
        if b <= chunk:
            return vfn(*args)
        if b % chunk:
            raise ValueError(f"batch size {b} must be a multiple of chunk={chunk} (or <= it)")
        split = lambda x: x.reshape((b // chunk, chunk) + x.shape[1:])
        out = jax.lax.map(lambda a: vfn(*a), jax.tree_util.tree_map(split, args))
        return jax.tree_util.tree_map(lambda x: x.reshape((b,) + x.shape[2:]), out)

    return wrapped


def stack_trees(trees: Sequence[Any]):
    """Stacks equally-shaped pytrees along a new leading axis (leaf [..] -> [len(trees), ..]): the
    per-task params of a suite, to vmap over them. The project's one pytree stacker."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)
