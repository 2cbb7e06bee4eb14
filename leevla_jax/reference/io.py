"""Manifest helpers of the golden-vector writers (files are written with leevla_jax.fileio)."""

from __future__ import annotations

import numpy as np


def describe(arrays: dict) -> dict:
    """{name: {"dtype", "shape"}} of a dict of arrays (None values are skipped)."""
    return {
        k: {"dtype": str(np.asarray(v).dtype), "shape": list(np.shape(v))}
        for k, v in arrays.items()
        if v is not None
    }
