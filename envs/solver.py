"""MJX's Newton constraint solver without LAPACK (issue 19; docs/ENVS.md "No LAPACK").

MJX's Newton step factors its nv x nv Hessian with `jax.scipy.linalg.cho_factor` / `cho_solve`,
which under `vmap` lower to JAX's batched LAPACK kernel, the one whose threads deadlocked vmapped
MJX batches on this CPU (SPEC §9). `newton_without_lapack()` points the `jax` name of MJX's solver
module, and only that module, at a view of jax whose two Cholesky calls are the unrolled
plain-jnp ones of `envs.ik`; every other name resolves to jax itself. It acts on what is traced
while it is active (a jitted function keeps what it was traced with), so `step`, the scenes'
physics step, runs `mjx.step` inside it: whatever traces `step` (jit, vmap, scan, grad) gets the
LAPACK-free Newton, and nothing else in the process is touched. A lock serializes the swap, so
threads that trace at once cannot restore each other's `jax` mid-trace.
"""

from __future__ import annotations

import contextlib
import threading
import types

import jax
from mujoco import mjx

from envs import ik


def _cho_factor(a, lower=False, **_):
    return ik.cholesky(a), True  # (L, lower): what cho_solve is handed back


def _cho_solve(factor, b, **_):
    return ik.cholesky_solve(factor[0], b)


class _JaxView(types.ModuleType):
    """`jax` with scipy.linalg.cho_factor / cho_solve replaced; everything else is jax's."""

    def __init__(self):
        super().__init__("jax")
        self.scipy = types.SimpleNamespace(
            linalg=types.SimpleNamespace(cho_factor=_cho_factor, cho_solve=_cho_solve)
        )

    def __getattr__(self, name):
        return getattr(jax, name)


_SWAP_LOCK = threading.RLock()  # re-entrant: a nested context restores the view, the outer one jax


@contextlib.contextmanager
def newton_without_lapack():
    """While active, MJX's Newton solver factors with `envs.ik.cholesky` (restored on exit)."""
    from mujoco.mjx._src import solver as mjx_solver

    with _SWAP_LOCK:
        saved = mjx_solver.jax
        mjx_solver.jax = _JaxView()
        try:
            yield
        finally:
            mjx_solver.jax = saved


def step(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """`mjx.step(m, d)` with Newton's Cholesky unrolled in jnp (the scenes' solver, envs/scene.py);
    for a CG model it is plain `mjx.step`."""
    with newton_without_lapack():
        return mjx.step(m, d)
