"""LEEVLA-JAX: a functional JAX/Flax reference implementation of the LEEVLA VLA policy.

Subpackages (data flows one way, lower layers never import higher ones):
  losses      pure jax.numpy losses of the paper (DPP, SDG, k-means, P2P, MC, action L1)
  reference   golden vectors for parity with other implementations
"""

__version__ = "0.1.0"
