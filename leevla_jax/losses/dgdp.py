"""Drift-guided dynamic prioritization: DPP and SDG, paper Eqs. (dpp_score) … (final_weight)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from leevla_jax.losses._checks import check_array, check_positive, check_same_shape
from leevla_jax.losses.similarity import cosine, normalize

RELEVANCE_EPS = 1e-12
RANGE_EPS = 1e-12


def dpp_scores(v_t, v_tT):
    """Dynamism θ_i = 1 − cos(v_{t,i}, v_{t+T,i}) (Eq. dpp_score). v_t, v_tT: [N, D] -> [N].

    Clipped to [0, 2]: float rounding can put a cosine a few ulps past ±1, and θ < 0 would push
    β = sigmoid(ω·θ) below its proven lower bound 0.5.
    """
    check_array("v_t", v_t, 2)
    check_same_shape("v_t", v_t, "v_tT", v_tT)
    return jnp.clip(1.0 - cosine(v_t, v_tT), 0.0, 2.0)


def instruction_relevance(x, c, c_mask):
    """r_i = max over valid j of ⟨x̃_i, c̃_j⟩ (Eq. pseudo_lable), x̃ = x / max(‖x‖, 1e-12).

    x: [N, d] projected vision tokens; c: [M, d] instruction token embeddings; c_mask: bool[M].
    A fully masked instruction has no relevant token: r = 0 everywhere (so SDG is neutral, ω = 1).
    """
    check_array("x", x, 2)
    check_array("c", c, 2, shape=(None, x.shape[1]))
    check_array("c_mask", c_mask, 1, kind="bool", shape=(c.shape[0],))
    sims = normalize(x, RELEVANCE_EPS) @ normalize(c, RELEVANCE_EPS).T  # [N, M]
    best = jnp.max(jnp.where(c_mask[None, :], sims, -jnp.inf), axis=-1)
    return jnp.where(jnp.any(c_mask), best, 0.0)


def sdg_factor(r_t, r_tT, tau: float = 1.0, delta: float = 0.25, tau_gain: float | None = None):
    """Semantic-drift guidance ω (Eqs. drift, gain). r_t, r_tT: [N] -> ω [N] ∈ [e^{-1/τ_g}, e^{1/τ_g}].

    Δ = clip((r_tT − r_t)/τ, −δ, δ); Δ̃ = 2(Δ − min Δ)/(max Δ − min Δ) − 1, or 0 where
    max Δ − min Δ ≤ 1e-12 (all-equal drift: neutral ω = 1); ω = exp(Δ̃/τ_gain), τ_gain = τ by
    default (the paper uses one τ for both).
    """
    check_array("r_t", r_t, 1)
    check_same_shape("r_t", r_t, "r_tT", r_tT)
    check_positive("tau", tau)
    check_positive("delta", delta)
    tau_gain = tau if tau_gain is None else tau_gain
    check_positive("tau_gain", tau_gain)
    drift = jnp.clip((r_tT - r_t) / tau, -delta, delta)
    lo, hi = jnp.min(drift), jnp.max(drift)
    spread = hi - lo
    has_spread = spread > RANGE_EPS
    scaled = 2.0 * (drift - lo) / jnp.where(has_spread, spread, 1.0) - 1.0
    return jnp.exp(jnp.where(has_spread, scaled, 0.0) / tau_gain)


def dgdp_weights(theta, omega):
    """β = sigmoid(ω·θ) (Eq. final_weight), stop-gradient. theta, omega: [N] -> β [N] ∈ [0.5, 1)."""
    check_array("theta", theta, 1)
    check_same_shape("theta", theta, "omega", omega)
    return jax.lax.stop_gradient(jax.nn.sigmoid(omega * theta))
