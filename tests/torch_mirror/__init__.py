"""PyTorch mirror of LEEVLA (test-only; torch==2.13.0 via the `.[torch]` extra). It is its own
code (plain functional torch, not a translation of the Flax modules), written from SPEC §2–§3,
docs/LOSSES.md, docs/MODEL.md and docs/parity.md; the few conventions none of them spell out
(the action head's LayerNorm eps 1e-5, Flax's parameter names) come from the model's config
and docstrings. This package is the `--impl` that `python -m leevla_jax.reference check` runs
in tests (docs/parity.md):

    python -m leevla_jax.reference check tests/golden --impl tests/torch_mirror

It exposes the SPEC §2 loss functions (torch tensors in and out; `kmeans` takes the stored
seeding uniforms instead of a JAX key) and `build_model(params, config)` for the model suite.
"""

from .losses import (
    action_l1,
    cosine,
    cosine_matrix,
    dgdp_weights,
    dpp_scores,
    instruction_relevance,
    kmeans,
    mc_loss,
    mutual_neighbors,
    p2p_loss,
    p2p_order,
    sdg_factor,
)

from .model import build_model

__all__ = [
    "action_l1",
    "cosine",
    "cosine_matrix",
    "dgdp_weights",
    "dpp_scores",
    "instruction_relevance",
    "kmeans",
    "mc_loss",
    "mutual_neighbors",
    "p2p_loss",
    "p2p_order",
    "sdg_factor",
    "build_model",
]
