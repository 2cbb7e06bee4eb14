"""LEEVLA model (SPEC §3): vision encoder, projector, language/proprio embeddings, Qwen2-style
bidirectional backbone, OFT action head and the training-only Future Feature Decoder."""

from leevla_jax.model.leevla import LEEVLA
from leevla_jax.model.policy import (
    Policy,
    abstract_params,
    count,
    dummy_inputs,
    inference_params,
    init_params,
    param_counts,
    policy_for,
    published_tower_count,
)

__all__ = [
    "LEEVLA",
    "Policy",
    "abstract_params",
    "count",
    "dummy_inputs",
    "inference_params",
    "init_params",
    "param_counts",
    "policy_for",
    "published_tower_count",
]
