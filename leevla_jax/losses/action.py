"""L1 action-chunk regression, paper Eq. (l1_loss); SPEC §2."""

from __future__ import annotations

import jax.numpy as jnp

from leevla_jax.losses._checks import check_array, check_same_shape


def action_l1(pred, target, mask=None):
    """(1/T) Σ_t Σ_f |pred − target|; with mask bool[T], the mean over valid steps only.

    pred, target: [T, F]. An all-False mask gives 0.0 (no valid step, no loss).
    """
    check_array("pred", pred, 2)
    check_same_shape("pred", pred, "target", target)
    per_step = jnp.sum(jnp.abs(pred - target), axis=-1)  # [T]
    if mask is None:
        return jnp.mean(per_step)
    check_array("mask", mask, 1, kind="bool", shape=(pred.shape[0],))
    return jnp.sum(jnp.where(mask, per_step, 0.0)) / jnp.maximum(jnp.sum(mask), 1)
