"""Small file helpers shared by the golden-vector writers (no pickle anywhere)."""

from __future__ import annotations

import numpy as np

from leevla_jax.fileio import write_atomic, write_json  # noqa: F401  (the writers' API)


def describe(arrays: dict) -> dict:
    """{name: {"dtype", "shape"}} of a dict of arrays (None values are skipped)."""
    return {k: {"dtype": str(np.asarray(v).dtype), "shape": list(np.shape(v))}
            for k, v in arrays.items() if v is not None}
