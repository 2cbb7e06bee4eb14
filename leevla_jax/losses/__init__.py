"""The LEEVLA loss library (SPEC §2): pure jax.numpy, single-sample functions, vmap for batches.

Paper equations: dpp_scores (dpp_score), instruction_relevance (pseudo_lable), sdg_factor
(drift, gain), dgdp_weights (final_weight), kmeans (joint_kmeans), p2p_order (cluster_sort),
p2p_loss (obs_pred), mutual_neighbors (pos_set), mc_loss (contrastive_loss), action_l1 (l1_loss).
"""

from leevla_jax.losses.action import action_l1
from leevla_jax.losses.batched import (
    AuxLossConfig,
    auxiliary_losses,
    dgdp_batch,
    p2p_structure,
    sffg_dgdp,
)
from leevla_jax.losses.contrastive import mc_loss, mutual_neighbors
from leevla_jax.losses.dgdp import dgdp_weights, dpp_scores, instruction_relevance, sdg_factor
from leevla_jax.losses.kmeans import (
    kmeans,
    kmeans_plus_plus_init,
    kmeans_seeding_uniforms,
    lloyd,
    p2p_order,
)
from leevla_jax.losses.p2p import p2p_loss
from leevla_jax.losses.similarity import cosine, cosine_matrix

__all__ = [
    "AuxLossConfig",
    "action_l1",
    "auxiliary_losses",
    "cosine",
    "cosine_matrix",
    "dgdp_batch",
    "dgdp_weights",
    "dpp_scores",
    "instruction_relevance",
    "kmeans",
    "kmeans_plus_plus_init",
    "kmeans_seeding_uniforms",
    "lloyd",
    "mc_loss",
    "mutual_neighbors",
    "p2p_loss",
    "p2p_order",
    "p2p_structure",
    "sdg_factor",
    "sffg_dgdp",
]
