"""Lambert shading of a depth / geom-id image (SPEC §9, docs/RENDER.md).

Normals come from the depth map's image-space gradient, using only neighbours on the same geom,
so silhouettes are not smeared. `_shade_cam` (the renderer's path) works in the camera frame from
linear depth; `shade` / `_shade_soa` in the world frame from the rays (the same u8 values).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from envs.render.geoms import geom_colors
from envs.render.rays import _image_plane


@dataclasses.dataclass(frozen=True)
class Shading:
    """Lambert shading model (docs/RENDER.md).

    intensity = ambient + headlight * max(0, n.(-ray)) + sun * max(0, n.sun_dir); rgb =
    clip(colour * intensity, 0, 1). n is the unit normal from the depth map's image-space gradient,
    oriented towards the camera.
    """

    ambient: float = 0.3
    headlight: float = 0.45
    sun: float = 0.35
    sun_dir: tuple[float, float, float] = (0.3, 0.2, 1.0)  # world frame, normalized on use
    background: tuple[float, float, float] = (0.45, 0.55, 0.7)


DEFAULT_SHADING = Shading()

# ----------------------------------------------------------------------------------------------
# Shading


def _fwd(x, axis):
    """x[i+1] - x[i] along axis 0 (rows) or 1 (columns): one pixel shorter."""
    n = x.shape[axis]
    return jax.lax.slice_in_dim(x, 1, n, axis=axis) - jax.lax.slice_in_dim(x, 0, n - 1, axis=axis)


def _pad1(x, axis, front, value):
    """Pad one pixel along axis, in front (front=True) or at the end."""
    pad = [(0, 0)] * x.ndim
    pad[axis] = (1, 0) if front else (0, 1)
    return jnp.pad(x, pad, constant_values=value)


def _neighbour_diffs(p, gid, axis):
    """Image-space differences of hit-point components p (3 x [H, W]) along axis, same geom only.

    Forward difference where the next pixel hits the same geom, else backward, else 0.
    """
    n = gid.shape[axis]
    same = jax.lax.slice_in_dim(gid, 1, n, axis=axis) == jax.lax.slice_in_dim(
        gid, 0, n - 1, axis=axis
    )  # pair (i, i+1) on one geom
    ok_next, ok_prev = _pad1(same, axis, False, False), _pad1(same, axis, True, False)
    out = []
    for c in p:
        f = _fwd(c, axis)
        out.append(
            jnp.where(
                ok_next,
                _pad1(f, axis, False, 0.0),
                jnp.where(ok_prev, _pad1(f, axis, True, 0.0), 0.0),
            )
        )
    return out


def _shade_soa(mjx_model, origin, dirs, depth, geom_id, shading):
    """`shade` on direction components dirs = [dx, dy, dz] (each [H, W])."""
    hit = geom_id >= 0
    t = jnp.where(hit, depth, 0.0)
    p = [origin[i] + t * dirs[i] for i in range(3)]  # hit points
    dx = _neighbour_diffs(p, geom_id, axis=1)  # d P / d column
    dy = _neighbour_diffs(p, geom_id, axis=0)  # d P / d row
    n = [
        dx[1] * dy[2] - dx[2] * dy[1],
        dx[2] * dy[0] - dx[0] * dy[2],
        dx[0] * dy[1] - dx[1] * dy[0],
    ]
    sun = np.asarray(shading.sun_dir, np.float64)
    sun = (sun / np.linalg.norm(sun)).astype(np.float32)
    norm2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
    ok = norm2 > 1e-24
    inv = jax.lax.rsqrt(jnp.maximum(norm2, 1e-30))
    nd = (n[0] * dirs[0] + n[1] * dirs[1] + n[2] * dirs[2]) * inv  # cos to the ray
    ns = (n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]) * inv  # cos to the sun
    # orient n towards the camera (n.dir < 0); no usable neighbour: n = -dir
    lam_head = jnp.where(ok, jnp.abs(nd), 1.0)
    lam_sun = jnp.maximum(
        0.0,
        jnp.where(
            ok,
            jnp.where(nd > 0, -ns, ns),
            -(dirs[0] * sun[0] + dirs[1] * sun[1] + dirs[2] * sun[2]),
        ),
    )
    light = shading.ambient + shading.headlight * lam_head + shading.sun * lam_sun  # [H, W]
    colors = geom_colors(mjx_model)
    g = jnp.maximum(geom_id, 0)
    rgb = [jnp.where(hit, colors[:, c][g] * light, shading.background[c]) for c in range(3)]
    rgb = jnp.stack(rgb, axis=-1)
    return jnp.round(jnp.clip(rgb, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def _select_diff(z, ok_next, ok_prev, axis):
    """Per pixel, the pixel pair used for the image-space difference along axis, as scalars.

    Returns (dz, z2, back): dz = z[pair end] - z[pair start], z2 = z at the pair end, back =
    1 where the backward pair (i-1, i) is used; dz = z2 = 0 where no neighbour is usable.
    """
    n = z.shape[axis]
    dz = _fwd(z, axis)
    z_next = jax.lax.slice_in_dim(z, 1, n, axis=axis)
    dz_s = jnp.where(
        ok_next, _pad1(dz, axis, False, 0.0), jnp.where(ok_prev, _pad1(dz, axis, True, 0.0), 0.0)
    )
    z2 = jnp.where(ok_next, _pad1(z_next, axis, False, 0.0), jnp.where(ok_prev, z, 0.0))
    back = jnp.where(ok_next, 0.0, jnp.where(ok_prev, 1.0, 0.0))
    return dz_s, z2, back


def _shade_cam(mjx_model, cam_xmat, half_h, depth, geom_id, shading):
    """`shade` computed in the camera frame from linear depth (same normals, fewer arrays).

    cam_xmat [3, 3], half_h = tan(fovy/2), depth / geom_id [H, W]. With P = z (x, y, -1)
    (z = linear depth, x/y the pixel's image-plane coordinates), the difference of two column
    neighbours (c, c+1) is exactly (dz x_c + z_{c+1} ax, dz y, -dz) and of two row neighbours
    (r, r+1) is (dz x, dz y_r - z_{r+1} ay, -dz), where ax, ay are the image-plane steps; the
    neighbour choice (same geom; forward, else backward) is as in `_neighbour_diffs`. Output
    equals `_shade_soa` on the world-frame rays (same u8 values in the goal scene).
    """
    height, width = geom_id.shape
    x, y = _image_plane(half_h, height, width)
    inv_r = jax.lax.rsqrt(x * x + y * y + 1.0)  # [H, W]
    lx, ly, lz = x * inv_r, y * inv_r, -inv_r  # unit rays, camera frame
    ax, ay = 2 * half_h * (width / height) / width, 2 * half_h / height
    hit = geom_id >= 0
    z = jnp.where(hit, depth, 0.0) * -lz  # linear depth (lz = -1/|(x, y, -1)|)
    same_c = geom_id[:, 1:] == geom_id[:, :-1]
    same_r = geom_id[1:, :] == geom_id[:-1, :]
    dzc, z2c, bc = _select_diff(z, _pad1(same_c, 1, False, False), _pad1(same_c, 1, True, False), 1)
    dzr, z2r, br = _select_diff(z, _pad1(same_r, 0, False, False), _pad1(same_r, 0, True, False), 0)
    # column pair start x0 = x - ax when backward; row pair start y0 = y + ay when backward
    dc = [dzc * (x - bc * ax) + z2c * ax, dzc * y, -dzc]
    dr = [dzr * x, dzr * (y + br * ay) - z2r * ay, -dzr]
    n = [
        dc[1] * dr[2] - dc[2] * dr[1],
        dc[2] * dr[0] - dc[0] * dr[2],
        dc[0] * dr[1] - dc[1] * dr[0],
    ]
    sun = np.asarray(shading.sun_dir, np.float64)
    sun = (sun / np.linalg.norm(sun)).astype(np.float32)
    sun_c = cam_xmat.T @ sun  # sun direction in the camera frame
    norm2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
    ok = norm2 > 1e-24
    inv = jax.lax.rsqrt(jnp.maximum(norm2, 1e-30))
    nd = (n[0] * lx + n[1] * ly + n[2] * lz) * inv
    ns = (n[0] * sun_c[0] + n[1] * sun_c[1] + n[2] * sun_c[2]) * inv
    lam_head = jnp.where(ok, jnp.abs(nd), 1.0)
    lam_sun = jnp.maximum(
        0.0,
        jnp.where(ok, jnp.where(nd > 0, -ns, ns), -(lx * sun_c[0] + ly * sun_c[1] + lz * sun_c[2])),
    )
    light = shading.ambient + shading.headlight * lam_head + shading.sun * lam_sun
    colors = geom_colors(mjx_model)
    g = jnp.maximum(geom_id, 0)
    rgb = [jnp.where(hit, colors[:, c][g] * light, shading.background[c]) for c in range(3)]
    rgb = jnp.stack(rgb, axis=-1)
    return jnp.round(jnp.clip(rgb, 0.0, 1.0) * 255.0).astype(jnp.uint8)


def shade(mjx_model, origin, directions, depth, geom_id, shading: Shading = DEFAULT_SHADING):
    """Colour a depth / geom-id image: u8[H, W, 3] (SPEC §9 Lambert shading).

    Args: origin f32[3], directions f32[H, W, 3] (unit), depth f32[H, W], geom_id i32[H, W].
    Normals: n = normalize(dP/dcol x dP/drow) of the hit points P = origin + depth * dir, using
    only neighbours on the same geom (silhouettes are not smeared), flipped to face the camera;
    pixels without a usable neighbour get n = -dir (full headlight). intensity = ambient +
    headlight max(0, -n.dir) + sun max(0, n.sun_dir); rgb = clip(colour * intensity) (Shading).
    """
    dirs = [directions[..., i] for i in range(3)]
    return _shade_soa(mjx_model, origin, dirs, depth, geom_id, shading)
