"""Position-embedding resampling, bit-for-bit the rule of `torch.nn.functional.interpolate(
mode="bicubic", align_corners=False)` (cubic convolution, A = -0.75, border-clamped taps),
which Hugging Face's DINOv2 / SigLIP `interpolate_pos_encoding` use when a tower runs at
another resolution than it was trained at (DINOv2-L/14 ships 518 px = 37x37 positions;
Prismatic/OpenVLA run it at 224 px = 16x16), and its `antialias=True` variant (PIL-style
cubic, A = -0.5, kernel stretched by the downscale factor), which HF's DINOv2-with-registers and
timm's `resample_abs_pos_embed` (Prismatic's loader) use. Done once at load time, in float64
NumPy; both checked against torch in tests/test_pretrained.py."""

from __future__ import annotations

import numpy as np

_A = -0.75


def _cubic_weights(t: np.ndarray) -> np.ndarray:
    """t: [n] fractional offsets -> [n, 4] weights of taps at offsets -1, 0, 1, 2."""

    def near(x):  # |x| <= 1
        return ((_A + 2) * x - (_A + 3)) * x * x + 1

    def far(x):  # 1 < |x| < 2
        return ((_A * x - 5 * _A) * x + 8 * _A) * x - 4 * _A

    return np.stack([far(t + 1), near(t), near(1 - t), far(2 - t)], axis=-1)


def _cubic(x: np.ndarray, a: float) -> np.ndarray:
    x = np.abs(x)
    near = ((a + 2) * x - (a + 3)) * x * x + 1
    far = (((x - 5) * x + 8) * x - 4) * a
    return np.where(x < 1, near, np.where(x < 2, far, 0.0))


def _antialias_matrix(n_in: int, n_out: int) -> np.ndarray:
    """torch's separable anti-aliased bicubic (upsample_bicubic2d_aa): support 2·scale when
    downscaling, weights normalized per output sample."""
    scale = n_in / n_out
    support, inv = (2.0 * scale, 1.0 / scale) if scale >= 1.0 else (2.0, 1.0)
    m = np.zeros((n_out, n_in))
    for i in range(n_out):
        center = scale * (i + 0.5)
        lo = max(int(center - support + 0.5), 0)
        hi = min(int(center + support + 0.5), n_in)
        w = _cubic((np.arange(lo, hi) - center + 0.5) * inv, -0.5)
        m[i, lo:hi] = w / w.sum()
    return m


def bicubic_matrix(n_in: int, n_out: int, antialias: bool = False) -> np.ndarray:
    """[n_out, n_in] linear map of 1-D bicubic resampling (align_corners=False)."""
    if antialias:
        return _antialias_matrix(n_in, n_out)
    scale = n_in / n_out
    src = (np.arange(n_out) + 0.5) * scale - 0.5  # not clamped for cubic (as torch)
    i0 = np.floor(src).astype(np.int64)
    w = _cubic_weights(src - i0)
    m = np.zeros((n_out, n_in))
    for k in range(4):
        idx = np.clip(i0 - 1 + k, 0, n_in - 1)
        np.add.at(m, (np.arange(n_out), idx), w[:, k])
    return m


def resample_grid(pos: np.ndarray, grid_out: int, antialias: bool = False) -> np.ndarray:
    """pos: [G*G, D] (raster order) -> [grid_out*grid_out, D]; identity when sizes agree."""
    n, d = pos.shape
    g = int(round(np.sqrt(n)))
    if g * g != n:
        raise ValueError(f"{n} position embeddings do not form a square grid")
    if g == grid_out:
        return pos
    m = bicubic_matrix(g, grid_out, antialias)
    x = pos.reshape(g, g, d).astype(np.float64)
    y = np.einsum("ih,hwd,jw->ijd", m, x, m)
    return y.reshape(grid_out * grid_out, d).astype(pos.dtype)
