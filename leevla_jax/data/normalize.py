"""Action / proprio normalization statistics (SPEC §5), saved as JSON next to the checkpoint.

Bounds normalization as in OpenVLA / OpenVLA-OFT:

    y = clip(2 (x − q01) / (q99 − q01) − 1, −1, 1)        for actions dims 0–5 and all 8 proprio dims
    y = 0                                                 where q99 − q01 < CONSTANT_EPS ("constant")
    y = 1 if x > 0 else 0                                 for the gripper action (dim 6): LIBERO's
                                                          −1 open / +1 close becomes 0 open / 1 close

q01 / q99 are the 1st / 99th percentiles over every frame of the training demos (NumPy's default
linear interpolation between order statistics).

What "exact inverse" means. `unnormalize` is x = (y + 1)(q99 − q01)/2 + q01 (constant dims: x = q01,
the constant; gripper: +1 where y > 0.5 else −1), computed in float64. It is an exact inverse on the
image of `normalize`: normalize(unnormalize(y)) == y for every y in [−1, 1] (to float rounding,
≤ 1e-6), and unnormalize(normalize(x)) == x for every x inside [q01, q99] and on the constant dims
and the gripper's ±1. Values outside [q01, q99] were clipped: they come back as q01 or q99 — the
clipped information is gone by design (it is what the policy is trained on).
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence

import numpy as np

from leevla_jax import fileio

CONSTANT_EPS = 1e-8
GRIPPER_DIM = 6
FORMAT_VERSION = 1


@dataclasses.dataclass(frozen=True)
class NormStats:
    """q01/q99 bounds. action_*: f64[7] (dim 6, the gripper, is binarized not scaled); proprio_*: f64[8]."""

    action_q01: np.ndarray
    action_q99: np.ndarray
    proprio_q01: np.ndarray
    proprio_q99: np.ndarray
    num_frames: int = 0

    def to_json(self) -> dict:
        return {
            "format_version": FORMAT_VERSION,
            "scheme": "q01/q99 bounds to [-1,1] with clipping; constant dims -> 0; "
            "gripper action (dim 6) -> 1 if x > 0 (close) else 0 (open)",
            "num_frames": int(self.num_frames),
            "action": {"q01": self.action_q01.tolist(), "q99": self.action_q99.tolist()},
            "proprio": {"q01": self.proprio_q01.tolist(), "q99": self.proprio_q99.tolist()},
        }

    @classmethod
    def from_json(cls, obj: dict, *, where: str = "<stats>") -> "NormStats":
        try:
            if obj.get("format_version") != FORMAT_VERSION:
                raise ValueError(
                    f"format_version {obj.get('format_version')!r} != {FORMAT_VERSION}"
                )
            a01, a99 = (np.asarray(obj["action"][k], np.float64) for k in ("q01", "q99"))
            p01, p99 = (np.asarray(obj["proprio"][k], np.float64) for k in ("q01", "q99"))
            for name, v, n in (
                ("action.q01", a01, 7),
                ("action.q99", a99, 7),
                ("proprio.q01", p01, 8),
                ("proprio.q99", p99, 8),
            ):
                if v.shape != (n,) or not np.all(np.isfinite(v)):
                    raise ValueError(f"{name} must be {n} finite numbers, got shape {v.shape}")
            if np.any(a99 < a01) or np.any(p99 < p01):
                raise ValueError("q99 < q01")
            return cls(a01, a99, p01, p99, int(obj.get("num_frames", 0)))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{where}: invalid normalization stats ({e!r})") from e

    def save(self, path: str | os.PathLike) -> None:
        """Writes JSON atomically (leevla_jax.fileio)."""
        fileio.write_json(path, self.to_json(), sort_keys=False)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "NormStats":
        path = os.fspath(path)
        if not os.path.isfile(path):
            raise FileNotFoundError(f"{path}: normalization stats file not found")
        with open(path) as fh:
            try:
                obj = json.load(fh)
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}: not JSON ({e})") from e
        return cls.from_json(obj, where=path)


def compute_stats(
    actions: Sequence[np.ndarray] | np.ndarray, proprio: Sequence[np.ndarray] | np.ndarray
) -> NormStats:
    """actions: [N,7] or a list of [T_i,7]; proprio: [N,8] or a list of [T_i,8] -> NormStats."""
    a = (
        np.concatenate([np.asarray(x, np.float64).reshape(-1, 7) for x in actions])
        if not isinstance(actions, np.ndarray)
        else np.asarray(actions, np.float64)
    )
    p = (
        np.concatenate([np.asarray(x, np.float64).reshape(-1, 8) for x in proprio])
        if not isinstance(proprio, np.ndarray)
        else np.asarray(proprio, np.float64)
    )
    if a.ndim != 2 or a.shape[1] != 7 or a.shape[0] == 0:
        raise ValueError(f"actions must be [N>0, 7], got {a.shape}")
    if p.ndim != 2 or p.shape[1] != 8 or p.shape[0] == 0:
        raise ValueError(f"proprio must be [N>0, 8], got {p.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(p))):
        raise ValueError("actions/proprio contain non-finite values")
    aq = np.quantile(a, [0.01, 0.99], axis=0)
    pq = np.quantile(p, [0.01, 0.99], axis=0)
    return NormStats(aq[0], aq[1], pq[0], pq[1], num_frames=int(a.shape[0]))


def _xp(x):
    """jax.numpy for jax arrays / tracers (so eval can unnormalize inside jit), else NumPy."""
    if isinstance(x, np.ndarray) or np.isscalar(x) or isinstance(x, (list, tuple)):
        return np, np.float64
    import jax.numpy as jnp

    return jnp, jnp.float32


def _scale(x, lo, hi):
    xp, dt = _xp(x)
    x = xp.asarray(x, dt)
    lo, hi = xp.asarray(lo, dt), xp.asarray(hi, dt)
    rng = hi - lo
    const = rng < CONSTANT_EPS
    y = 2.0 * (x - lo) / xp.where(const, 1.0, rng) - 1.0
    return xp.where(const, 0.0, xp.clip(y, -1.0, 1.0))


def _unscale(y, lo, hi):
    xp, dt = _xp(y)
    y = xp.clip(xp.asarray(y, dt), -1.0, 1.0)
    lo, hi = xp.asarray(lo, dt), xp.asarray(hi, dt)
    rng = hi - lo
    const = rng < CONSTANT_EPS
    return xp.where(const, lo, (y + 1.0) * 0.5 * rng + lo)


def _check_last(x, n, name):
    if x.shape[-1] != n:
        raise ValueError(f"{name} must end in {n}, got shape {tuple(x.shape)}")


def normalize_actions(actions, stats: NormStats):
    """actions: [..., 7] raw -> f32[..., 7]: dims 0–5 in [−1, 1], dim 6 in {0, 1}.

    NumPy in, NumPy out (computed in float64); jax in, jax out (float32, jit-able).
    """
    xp, _ = _xp(actions)
    actions = xp.asarray(actions)
    _check_last(actions, 7, "actions")
    scaled = _scale(actions, stats.action_q01, stats.action_q99)
    grip = (actions[..., GRIPPER_DIM : GRIPPER_DIM + 1] > 0).astype(scaled.dtype)
    is_grip = np.arange(7) == GRIPPER_DIM
    return xp.where(is_grip, grip, scaled).astype(np.float32)


def unnormalize_actions(actions, stats: NormStats):
    """Inverse of `normalize_actions`: [..., 7] -> f32[..., 7] in env units (gripper ±1, threshold 0.5)."""
    xp, _ = _xp(actions)
    actions = xp.asarray(actions)
    _check_last(actions, 7, "actions")
    raw = _unscale(actions, stats.action_q01, stats.action_q99)
    grip = xp.where(actions[..., GRIPPER_DIM : GRIPPER_DIM + 1] > 0.5, 1.0, -1.0).astype(raw.dtype)
    is_grip = np.arange(7) == GRIPPER_DIM
    return xp.where(is_grip, grip, raw).astype(np.float32)


def normalize_proprio(proprio, stats: NormStats):
    """proprio: [..., 8] raw -> f32[..., 8] in [−1, 1]."""
    xp, _ = _xp(proprio)
    proprio = xp.asarray(proprio)
    _check_last(proprio, 8, "proprio")
    return _scale(proprio, stats.proprio_q01, stats.proprio_q99).astype(np.float32)


def unnormalize_proprio(proprio, stats: NormStats):
    """Inverse of `normalize_proprio`."""
    xp, _ = _xp(proprio)
    proprio = xp.asarray(proprio)
    _check_last(proprio, 8, "proprio")
    return _unscale(proprio, stats.proprio_q01, stats.proprio_q99).astype(np.float32)
