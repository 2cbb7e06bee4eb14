"""Jittable ray-cast camera renderer on top of `mujoco.mjx.ray` (SPEC §4, §9).

One picture = one ray per pixel from the camera centre, intersected with the visible geoms by
the per-geom-type routines of `mujoco.mjx._src.ray` (`_ray_plane`, `_ray_sphere`, ...), here in
structure-of-arrays form (same formulas, separate x/y/z arrays: ~10x faster on XLA CPU than
vmapping the scalar routines). `cast_camera` culls exactly: the image is cut into 8x8 tiles and a
geom is intersected only with the tiles its projected bounding box overlaps, in fixed-size passes
over the candidate (tile, geom) pairs. The nearest hit per pixel gives depth and geom id; the
colour is the geom's rgba (or its material's) with Lambert shading whose normals come from the
depth map's image-space gradient (SPEC §9). Design and figures: docs/RENDER.md.

Conventions (shared interface (A), docs/RENDER.md):
  * MuJoCo camera frame: the camera looks along its -z axis, x to the right, y up;
    `cam_fovy` is the vertical field of view in degrees; rays go through pixel centres.
  * Image row 0 is the TOP of the picture, column 0 the left (a normal image file).
  * depth = distance along the unit ray to the first hit, -1.0 where nothing is hit (geom id -1
    there, background colour in rgb). Same as `mujoco.mj_ray` with unit directions.
  * Visible geoms follow `mujoco.mj_ray`: geoms whose (material) alpha is 0 are skipped, and an
    optional 6-entry 0/1 `geomgroup` mask hides whole groups (e.g. the hand in the wrist camera).

Everything is a pure function of (mjx_model, data) arrays: usable inside `jax.jit` and under
`jax.vmap` over environments (data batched) and cameras (a Python loop, see `render_cameras`).
The model's per-geom type / group tables are static numpy (as in `mjx.ray`), so the set of
candidate geoms is fixed at trace time.

Modules: `rays` (camera rays), `intersect` (ray-geom distances per geom type), `geoms` (visible
geoms, colours), `cast` (nearest hit, tile culling), `shade` (Lambert shading), `native` (the
float64 MuJoCo reference of the cross-checks); this module composes them into `render` and
`render_cameras`.
"""

from __future__ import annotations

from typing import Sequence

import jax
import jax.numpy as jnp

from envs.render.cast import DEFAULT_CAST, CastConfig, _cast_camera_soa, cast_camera, cast_rays
from envs.render.geoms import geom_colors, visible_geoms
from envs.render.rays import _half_height, _rays_soa, camera_rays, camera_rays_local
from envs.render.shade import DEFAULT_SHADING, Shading, _shade_cam, shade

__all__ = [
    "CastConfig",
    "DEFAULT_CAST",
    "Shading",
    "DEFAULT_SHADING",
    "camera_rays",
    "camera_rays_local",
    "cast_camera",
    "cast_rays",
    "shade",
    "render",
    "render_cameras",
    "visible_geoms",
    "geom_colors",
]


def render(
    mjx_model,
    data,
    camera_id: int,
    height: int,
    width: int,
    *,
    geomgroup=None,
    shading: Shading = DEFAULT_SHADING,
    config: CastConfig = DEFAULT_CAST,
):
    """Render camera `camera_id`: (rgb u8[H,W,3], depth f32[H,W], geom_id i32[H,W]).

    depth is the distance along the unit ray, -1.0 where nothing is hit (geom_id -1, background
    colour). Row 0 is the top of the picture. geomgroup: None (all groups) or 6 entries of 0/1.
    jit / vmap friendly (camera_id, height, width, geomgroup, shading, config are static).
    """
    origin, dirs = _rays_soa(mjx_model, data, camera_id, height, width)
    depth, gid = _cast_camera_soa(
        mjx_model, data, camera_id, height, width, origin, dirs, geomgroup, config
    )
    rgb = _shade_cam(
        mjx_model, data.cam_xmat[camera_id], _half_height(mjx_model, camera_id), depth, gid, shading
    )
    return rgb, depth, gid


def render_cameras(
    mjx_model,
    data,
    camera_ids: Sequence[int],
    height: int,
    width: int,
    geomgroups: Sequence | None = None,
    *,
    shading: Shading = DEFAULT_SHADING,
    config: CastConfig = DEFAULT_CAST,
):
    """Render several cameras of one scene in one call.

    Args:
      camera_ids: C camera ids; geomgroups: None or C entries, each None or a 6-entry 0/1 mask.
    Returns:
      rgb u8[C,H,W,3], depth f32[C,H,W], geom_id i32[C,H,W].
    """
    camera_ids = list(camera_ids)
    if geomgroups is None:
        geomgroups = [None] * len(camera_ids)
    if len(geomgroups) != len(camera_ids):
        raise ValueError(
            f"geomgroups has {len(geomgroups)} entries but camera_ids has {len(camera_ids)}"
        )
    rays = [_rays_soa(mjx_model, data, c, height, width) for c in camera_ids]
    casts = [
        _cast_camera_soa(mjx_model, data, c, height, width, o, dirs, g, config)
        for c, (o, dirs), g in zip(camera_ids, rays, geomgroups)
    ]
    depth = jnp.stack([dep for dep, _ in casts])
    gid = jnp.stack([g for _, g in casts])
    xmat = jnp.stack([data.cam_xmat[c] for c in camera_ids])  # [C, 3, 3]
    half_h = jnp.stack([_half_height(mjx_model, c) for c in camera_ids])  # [C]
    # one shading program looped over the cameras: measured in bench/render.py, C shadings
    # inlined side by side ran up to 2-3x slower on XLA CPU (a vmap over C too)
    rgb = jax.lax.map(lambda a: _shade_cam(mjx_model, *a, shading), (xmat, half_h, depth, gid))
    return rgb, depth, gid
