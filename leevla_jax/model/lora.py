"""LoRA (Hu et al. 2021) for the backbone's projections, as OpenVLA-OFT fine-tunes its LLM
(rank 32, alpha = min(rank, 16)).

`LoRADense` is a drop-in for `nn.Dense` on 2-D inputs with the SAME parameter names (`kernel`,
`bias`) plus `lora_a` [D_in, r] and `lora_b` [r, D_out]:

    y = x W + b + (alpha / r) (x A) B

B starts at zero, so a freshly wrapped layer computes exactly what the pretrained one did; A is
PEFT's kaiming-uniform (bound 1/sqrt(D_in)). Which leaves are trained (the adapters, not W) is
decided by the optimizer side: `lora_trainable_mask` (used by model/pretrained/finetune.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import flax.linen as nn

LORA_LEAVES = ("lora_a", "lora_b")


class LoRADense(nn.Module):
    """x: [N, D_in] -> [N, features]."""

    features: int
    rank: int
    alpha: float = 16.0
    use_bias: bool = True
    kernel_init: nn.initializers.Initializer = nn.initializers.normal(0.02)

    @nn.compact
    def __call__(self, x):
        if self.rank < 1:
            raise ValueError(f"LoRA rank must be >= 1, got {self.rank}")
        d_in = x.shape[-1]
        kernel = self.param("kernel", self.kernel_init, (d_in, self.features))
        y = jnp.dot(x, kernel)
        if self.use_bias:
            y = y + self.param("bias", nn.initializers.zeros, (self.features,))
        a = self.param(
            "lora_a",
            nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform"),
            (d_in, self.rank),
        )
        b = self.param("lora_b", nn.initializers.zeros, (self.rank, self.features))
        return y + (self.alpha / self.rank) * jnp.dot(jnp.dot(x, a), b)


def dense(
    features: int,
    *,
    use_bias: bool,
    name: str,
    kernel_init,
    lora_rank: int = 0,
    lora_alpha: float = 16.0,
):
    """nn.Dense when lora_rank == 0 (bit-identical to the plain layer), else LoRADense."""
    if lora_rank:
        return LoRADense(features, lora_rank, lora_alpha, use_bias, kernel_init, name=name)
    return nn.Dense(features, use_bias=use_bias, kernel_init=kernel_init, name=name)


def lora_trainable_mask(params, frozen_top=("backbone", "embed")):
    """bool pytree like params: False for the pretrained LLM's own weights (every leaf under the
    `frozen_top` subtrees except the LoRA adapters), True elsewhere (adapters, vision, projector,
    proprio, action head, decoder)."""

    def leaf(path, _):
        keys = [getattr(k, "key", str(k)) for k in path]
        return not (keys[0] in frozen_top and keys[-1] not in LORA_LEAVES)

    return jax.tree_util.tree_map_with_path(leaf, params)


def merge_lora(params, alpha_over_rank: float):
    """Fold every adapter into its kernel (W + (alpha/r) A B) and drop lora_a / lora_b: the
    parameters of the same model with lora_rank = 0 (for export / inference without LoRA)."""
    if isinstance(params, dict):
        if "lora_a" in params and "lora_b" in params:
            out = {k: v for k, v in params.items() if k not in LORA_LEAVES}
            out["kernel"] = params["kernel"] + alpha_over_rank * params["lora_a"] @ params["lora_b"]
            return out
        return {k: merge_lora(v, alpha_over_rank) for k, v in params.items()}
    return params
