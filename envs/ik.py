"""Rotation maths and the damped-least-squares IK controller (SPEC §4, §9), pure JAX.

The 7-D action (LIBERO / OSC convention) is a pose *delta* relative to the current tool pose:
    p* = p + 0.05 a[0:3]              (metres)
    R* = exp(0.5 a[3:6]) R            (world-frame axis-angle, radians)
and the controller turns (p*, R*) into joint position targets for the arm servos with a few
damped-least-squares iterations on `mjx.jac`:
    e  = [p* - p(q);  log(R* R(q)^T)]          (log map: the proper rotation vector, SPEC §9)
    dq = J^T (J J^T + lambda^2 I)^-1 e,        q <- q + dq.
A `vee(R* R^T - R R*^T)/2` error would vanish at 180 degrees and stall (SPEC §9); the log map here
goes through a unit quaternion and `atan2`, which is exact up to pi.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

POS_SCALE = 0.05  # metres per unit action
ROT_SCALE = 0.5  # radians per unit action


def mat_to_quat(r: jax.Array) -> jax.Array:
    """Rotation matrix [3,3] -> unit quaternion [4] (w, x, y, z) with w >= 0 (Shepperd's method)."""
    t = jnp.trace(r)
    cands = jnp.stack(
        [
            jnp.array([1.0 + t, r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]),
            jnp.array(
                [
                    r[2, 1] - r[1, 2],
                    1.0 + r[0, 0] - r[1, 1] - r[2, 2],
                    r[0, 1] + r[1, 0],
                    r[0, 2] + r[2, 0],
                ]
            ),
            jnp.array(
                [
                    r[0, 2] - r[2, 0],
                    r[0, 1] + r[1, 0],
                    1.0 - r[0, 0] + r[1, 1] - r[2, 2],
                    r[1, 2] + r[2, 1],
                ]
            ),
            jnp.array(
                [
                    r[1, 0] - r[0, 1],
                    r[0, 2] + r[2, 0],
                    r[1, 2] + r[2, 1],
                    1.0 - r[0, 0] - r[1, 1] + r[2, 2],
                ]
            ),
        ]
    )
    # Pick the numerically largest component's formula.
    k = jnp.argmax(jnp.array([t, r[0, 0], r[1, 1], r[2, 2]]))
    q = cands[k]
    q = q / jnp.linalg.norm(q)
    return q * jnp.where(q[0] < 0, -1.0, 1.0)


def quat_to_axis_angle(q: jax.Array) -> jax.Array:
    """Unit quaternion [4] (w, x, y, z) -> rotation vector [3] (axis * angle, angle in [0, pi])."""
    q = q * jnp.where(q[0] < 0, -1.0, 1.0)
    v = q[1:]
    s = jnp.linalg.norm(v)
    angle = 2.0 * jnp.arctan2(s, q[0])
    # angle / s -> 2 / w as s -> 0 (small-angle limit), written so that neither branch divides by 0.
    scale = jnp.where(s > 1e-7, angle / jnp.maximum(s, 1e-7), 2.0 / jnp.maximum(q[0], 1e-7))
    return v * scale


def log_map(r: jax.Array) -> jax.Array:
    """SO(3) log: rotation matrix [3,3] -> rotation vector [3]."""
    return quat_to_axis_angle(mat_to_quat(r))


def exp_map(w: jax.Array) -> jax.Array:
    """SO(3) exp (Rodrigues): rotation vector [3] -> rotation matrix [3,3]."""
    theta = jnp.linalg.norm(w)
    safe = jnp.maximum(theta, 1e-9)
    k = w / safe
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    small = theta < 1e-9
    sin_t = jnp.where(small, 0.0, jnp.sin(theta))
    one_m_cos = jnp.where(small, 0.0, 1.0 - jnp.cos(theta))
    return jnp.eye(3) + sin_t * kx + one_m_cos * (kx @ kx)


def tool_pose(d: mjx.Data, site_id: int) -> tuple[jax.Array, jax.Array]:
    """(position [3], rotation [3,3]) of a site; needs fresh kinematics in `d`."""
    return d.site_xpos[site_id], d.site_xmat[site_id].reshape(3, 3)


def target_pose(p: jax.Array, r: jax.Array, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Target tool pose for a sanitized action [7] from the current pose (p [3], R [3,3])."""
    return p + POS_SCALE * action[:3], exp_map(ROT_SCALE * action[3:6]) @ r


def pose_error(p_t, r_t, p, r) -> jax.Array:
    """[6] = (p_t - p, log(R_t R^T)) in the world frame."""
    return jnp.concatenate([p_t - p, log_map(r_t @ r.T)])


def cholesky(a: jax.Array) -> jax.Array:
    """Lower-triangular L [n, n] with L L^T = A for a small symmetric positive-definite A [n, n],
    by an unrolled Cholesky factorization in plain jnp ops (pivots clamped at 1e-12).

    Deliberately not `jnp.linalg.cholesky`: under `vmap` that becomes JAX's batched LAPACK
    kernel, and those kernels are where vmapped MJX batches deadlocked on this CPU (SPEC §9); a
    `jit(vmap(env.step))` over 128 envs with a LAPACK solve in the IK hung.
    """
    n = a.shape[0]
    l = jnp.zeros_like(a)
    for j in range(n):
        s = a[j, j] - jnp.sum(l[j, :j] ** 2)
        ljj = jnp.sqrt(jnp.maximum(s, 1e-12))
        l = l.at[j, j].set(ljj)
        if j + 1 < n:
            col = (a[j + 1 :, j] - l[j + 1 :, :j] @ l[j, :j]) / ljj
            l = l.at[j + 1 :, j].set(col)
    return l


def cholesky_solve(l: jax.Array, b: jax.Array) -> jax.Array:
    """x = (L L^T)^-1 b for L [n, n] from `cholesky` and b [n]: two unrolled substitutions."""
    n = l.shape[0]
    y = jnp.zeros_like(b)
    for i in range(n):  # L y = b
        y = y.at[i].set((b[i] - l[i, :i] @ y[:i]) / l[i, i])
    x = jnp.zeros_like(b)
    for i in reversed(range(n)):  # L^T x = y
        x = x.at[i].set((y[i] - l[i + 1 :, i] @ x[i + 1 :]) / l[i, i])
    return x


def spd_solve(a: jax.Array, b: jax.Array) -> jax.Array:
    """x = A^-1 b for a small symmetric positive-definite A [n, n] (b [n]), LAPACK-free
    (`cholesky`, `cholesky_solve`)."""
    return cholesky_solve(cholesky(a), b)


def dls_step(jac: jax.Array, err: jax.Array, damping: float) -> jax.Array:
    """One damped-least-squares update dq [n] = J^T (J J^T + lambda^2 I)^-1 e for J [6, n]."""
    jjt = jac @ jac.T + (damping**2) * jnp.eye(jac.shape[0])
    return jac.T @ spd_solve(jjt, err)


def solve_ik(
    m: mjx.Model,
    d: mjx.Data,
    p_t: jax.Array,
    r_t: jax.Array,
    *,
    site_id: int,
    body_id: int,
    qpos_ids: jax.Array,
    dof_ids: jax.Array,
    iters: int = 2,
    damping: float = 0.05,
    max_dq: float = 0.5,
) -> tuple[jax.Array, jax.Array]:
    """Joint targets [n] for the arm joints that move the site towards (p_t, R_t).

    `d` must hold fresh kinematics and com_pos for its qpos (the env keeps it so); each iteration
    after the first re-runs `mjx.kinematics` + `mjx.com_pos` at the updated joints. Returns
    (q_arm [n], final pose error [6]). Per-iteration joint steps are clipped to `max_dq` rad so a
    far target cannot fling the arm.
    """
    q = d.qpos

    def one(carry, i):
        q, d = carry
        d = jax.lax.cond(
            i > 0, lambda: mjx.com_pos(m, mjx.kinematics(m, d.replace(qpos=q))), lambda: d
        )
        p, r = tool_pose(d, site_id)
        jacp, jacr = mjx.jac(m, d, p, body_id)  # [nv, 3] each
        jac = jnp.concatenate([jacp[dof_ids].T, jacr[dof_ids].T], axis=0)  # [6, n]
        err = pose_error(p_t, r_t, p, r)
        dq = jnp.clip(dls_step(jac, err, damping), -max_dq, max_dq)
        return (q.at[qpos_ids].add(dq), d), err

    (q, d), errs = jax.lax.scan(one, (q, d), jnp.arange(iters))
    return q[qpos_ids], errs[-1]
