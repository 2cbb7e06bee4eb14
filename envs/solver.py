"""MJX's Newton constraint solver without LAPACK (issue 19; docs/ENVS.md "No LAPACK").

MJX's Newton step factors its nv x nv Hessian with `jax.scipy.linalg.cho_factor` / `cho_solve`,
which under `vmap` lower to JAX's batched LAPACK kernel, the one whose threads deadlocked vmapped
MJX batches on this CPU (SPEC §9). `newton_without_lapack()` points the `jax` name of MJX's solver
module, and only that module, at a view of jax whose two Cholesky calls are the unrolled
plain-jnp ones of `envs.ik`; every other name resolves to jax itself. It acts on what is traced
while it is active (a jitted function keeps what it was traced with).
"""

from __future__ import annotations

import contextlib
import types

import jax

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


@contextlib.contextmanager
def newton_without_lapack():
    """While active, MJX's Newton solver factors with `envs.ik.cholesky` (restored on exit)."""
    from mujoco.mjx._src import solver as mjx_solver

    saved = mjx_solver.jax
    mjx_solver.jax = _JaxView()
    try:
        yield
    finally:
        mjx_solver.jax = saved
