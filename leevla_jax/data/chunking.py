"""Action chunks and future frames of training samples (SPEC §5; paper: a[t:t+T] and frame t+T).

Pure index arithmetic on NumPy arrays: a sample is a frame t of an episode of length L.

    action indices  t + k, k = 0..T−1, clamped to L − 1   (past the end the LAST action repeats)
    action_mask     t + k < L                              (False on the repeated tail)
    future index    min(t + T, L − 1)                      (the frame t+T, clamped to the last frame)
"""

from __future__ import annotations

import numpy as np


def chunk_indices(
    t: np.ndarray, length: np.ndarray, chunk: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t: i[N] frame within its episode, length: i[N] (or scalar) episode lengths, chunk: T.

    Returns (action_idx i64[N,T], action_mask bool[N,T], future_idx i64[N]), indices within the
    episode. Raises ValueError for t outside [0, L) or chunk < 1.
    """
    if chunk < 1:
        raise ValueError(f"chunk must be >= 1, got {chunk}")
    t = np.asarray(t, np.int64)
    length = np.broadcast_to(np.asarray(length, np.int64), t.shape)
    if np.any(t < 0) or np.any(t >= length):
        bad = int(np.flatnonzero((t < 0) | (t >= length))[0])
        raise ValueError(
            f"frame index t={int(t[bad])} outside its episode of length {int(length[bad])}"
        )
    raw = t[:, None] + np.arange(chunk, dtype=np.int64)[None, :]
    last = (length - 1)[:, None]
    return np.minimum(raw, last), raw <= last, np.minimum(t + chunk, length - 1)
