"""Nearest hit per ray: the dense cast (every geom x every ray) and the culled camera cast.

`cast_camera` cuts the image into 8x8 tiles and intersects a geom only with the tiles its
projected bounding box overlaps, in fixed-size passes over the candidate (tile, geom) pairs; the
result equals the dense cast's (docs/RENDER.md). Ties go to the lowest geom id, as in mjx.ray.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco.mjx._src.types import GeomType

from envs.render.geoms import _dyn_visible, _static_alpha, visible_geoms
from envs.render.intersect import _type_dist, _type_geoms
from envs.render.rays import _rays_soa


def _check_method(method):
    if method not in ("soa", "mjx"):
        raise ValueError(f"method must be 'soa' or 'mjx', got {method!r}")


def _merge(best, best_id, dist, ids_of_min, axis):
    """Fold [.., G, ..] distances into the running nearest hit (first minimum wins ties)."""
    k = jnp.argmin(dist, axis=axis, keepdims=True)  # first minimum, as mjx.ray's argmin
    d_min = jnp.squeeze(jnp.take_along_axis(dist, k, axis=axis), axis)
    gid = ids_of_min(jnp.squeeze(k, axis))
    closer = d_min < best  # strict: earlier types / passes (lower ids) win ties, as mjx.ray
    return jnp.where(closer, d_min, best), jnp.where(closer, gid, best_id)


def _cast_dense(mjx_model, data, origin, vec, geomgroup, method):
    """Every candidate geom x every ray; vec = [vx, vy, vz] each [P]: (dist [P] inf = miss, id)."""
    cands = visible_geoms(mjx_model, geomgroup)
    static_alpha = _static_alpha(mjx_model) is not None
    dirs_c = [c[None] for c in vec]  # 3 x [1, P]
    best = jnp.full(vec[0].shape, jnp.inf, vec[0].dtype)
    best_id = jnp.full(vec[0].shape, -1, jnp.int32)
    for gtype, ids in cands.items():
        xmat, lpnt, size = _type_geoms(mjx_model, data, origin, ids)
        dist = _type_dist(gtype, xmat, lpnt, size, dirs_c, method)  # [G, P]
        if not static_alpha:
            dist = jnp.where(_dyn_visible(mjx_model, ids)[:, None], dist, jnp.inf)
        ids_j = jnp.asarray(ids, jnp.int32)
        best, best_id = _merge(best, best_id, dist, lambda k, ids_j=ids_j: ids_j[k], axis=0)
    hit = jnp.isfinite(best)
    return jnp.where(hit, best, -1.0), jnp.where(hit, best_id, -1)


def cast_rays(mjx_model, data, origin, directions, *, geomgroup=None, method: str = "soa"):
    """Nearest hit of rays from one origin, exactly as `mjx.ray` / `mujoco.mj_multiRay`.

    Every candidate geom is tested against every ray (see `cast_camera` for the culled path).

    Args:
      origin: f32[3] shared ray origin (world frame).
      directions: f32[..., 3] ray directions (world frame; unit for depth = distance).
      geomgroup: None or 6 entries of 0/1 (hide groups), as `mujoco.mj_ray`.
      method: "soa" (component-array routines, fast) or "mjx" (mjx.ray's routines; reference).

    Returns:
      dist f32[...] (-1 where nothing is hit) and geom id i32[...] (-1 where nothing is hit).
    """
    _check_method(method)
    shape = directions.shape[:-1]
    vec = directions.reshape(-1, 3)
    dist, gid = _cast_dense(
        mjx_model, data, origin, [vec[:, i] for i in range(3)], geomgroup, method
    )
    return dist.reshape(shape), gid.reshape(shape)


@dataclasses.dataclass(frozen=True)
class CastConfig:
    """How `cast_camera` organizes the work. The result is the same for every setting.

    tile: the image is cut into tile x tile pixel tiles; a geom is intersected with a tile's rays
      only if its projected bounding box overlaps the tile. None = every geom x every pixel.
    pairs_per_tile: work budget of one pass, in (tile, geom) pairs per tile: each pass of a geom
      type intersects ceil(pairs_per_tile * n_tiles) candidate pairs; more candidates take more
      passes (a loop whose trip count is the maximum over the vmapped batch), so no hit is lost.
    method: "soa" (component-array routines) or "mjx" (mjx.ray's routines vmapped; reference).
    """

    tile: int | None = 8
    pairs_per_tile: float = 1.0
    method: str = "soa"


DEFAULT_CAST = CastConfig()

_CORNERS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], np.float32
)  # [8, 3]
_BBOX_MARGIN = 0.01  # pixels of slack in the tile test: only ever adds candidates


def _local_half_extent(gtype, size):
    """[G, 3] half extents of an axis-aligned box (geom frame) that contains the geom."""
    if gtype == GeomType.SPHERE:
        return jnp.repeat(size[:, :1], 3, axis=1)
    if gtype == GeomType.CAPSULE:
        r, h = size[:, 0], size[:, 1]
        return jnp.stack([r, r, h + r], axis=1)
    if gtype in (GeomType.ELLIPSOID, GeomType.BOX):
        return size
    raise ValueError(f"no bounding box for geom type {gtype}")


def _pixel_bbox(mjx_model, data, camera_id, height, width, gtype, ids):
    """Projected bounding box of each geom in pixel-centre coordinates.

    Returns rmin, rmax, cmin, cmax [G] (row / column of pixel centres, row 0 = top) and
    behind [G] (the geom lies wholly behind the camera: no ray can hit it). A geom whose box
    straddles the camera plane gets the whole image. Exact culling: a ray through a pixel centre
    that hits the geom hits its box, whose projection (all corners in front: a projective map
    keeps convexity) lies in the bounding box of the projected corners.
    """
    half = _local_half_extent(gtype, mjx_model.geom_size[ids])  # [G, 3]
    corners = _CORNERS[None] * half[:, None]  # [G, 8, 3]
    world = data.geom_xpos[ids][:, None] + jnp.einsum("gij,gkj->gki", data.geom_xmat[ids], corners)
    cam = jnp.einsum("ji,gkj->gki", data.cam_xmat[camera_id], world - data.cam_xpos[camera_id])
    depth = -cam[..., 2]  # > 0 in front of the camera
    front = jnp.all(depth > 1e-6, axis=1)
    behind = jnp.all(depth <= 0, axis=1)
    z = jnp.maximum(depth, 1e-6)
    half_h = jnp.tan(jnp.deg2rad(mjx_model.cam_fovy[camera_id]) / 2)
    half_w = half_h * (width / height)
    col = (cam[..., 0] / z / half_w + 1.0) * (width / 2) - 0.5
    row = (1.0 - cam[..., 1] / z / half_h) * (height / 2) - 0.5
    inf = jnp.inf
    rmin = jnp.where(front, jnp.min(row, 1), -inf)
    rmax = jnp.where(front, jnp.max(row, 1), inf)
    cmin = jnp.where(front, jnp.min(col, 1), -inf)
    cmax = jnp.where(front, jnp.max(col, 1), inf)
    return rmin, rmax, cmin, cmax, behind


def cast_camera(
    mjx_model,
    data,
    camera_id: int,
    height: int,
    width: int,
    *,
    geomgroup=None,
    config: CastConfig = DEFAULT_CAST,
):
    """Depth and geom id of camera `camera_id`'s pixel rays: (depth f32[H,W], geom_id i32[H,W]).

    Same result as `cast_rays(*camera_rays(...))` (-1 where nothing is hit), faster: each
    tile x tile pixel tile intersects only the geoms whose projected bounding box overlaps it
    (`_pixel_bbox`). The candidate (tile, geom) pairs of a geom type are processed in fixed-size
    passes (static shapes), each reduced per tile with a scatter-min; among equal distances the
    lowest geom id wins, as in mjx.ray. Planes are unbounded and always intersected.
    """
    origin, dirs = _rays_soa(mjx_model, data, camera_id, height, width)
    return _cast_camera_soa(
        mjx_model, data, camera_id, height, width, origin, dirs, geomgroup, config
    )


def _cast_camera_soa(mjx_model, data, camera_id, height, width, origin, dirs, geomgroup, config):
    """`cast_camera` on ray components dirs = [dx, dy, dz] (each broadcastable to [H, W])."""
    _check_method(config.method)
    dirs = [jnp.broadcast_to(c, (height, width)) for c in dirs]
    t = config.tile
    if t is None:
        dist, gid = _cast_dense(
            mjx_model, data, origin, [c.reshape(-1) for c in dirs], geomgroup, config.method
        )
        return dist.reshape(height, width), gid.reshape(height, width)
    if isinstance(t, bool) or not isinstance(t, int) or t <= 0:
        raise ValueError(f"CastConfig.tile must be None or a positive int, got {t!r}")
    if not config.pairs_per_tile > 0:
        raise ValueError(f"CastConfig.pairs_per_tile must be > 0, got {config.pairs_per_tile!r}")
    cands = visible_geoms(mjx_model, geomgroup)
    static_alpha = _static_alpha(mjx_model) is not None
    # pad to whole tiles with edge rays (cropped after); tiles 3 x [N, Q], N = nr * nc, Q = t * t
    nr, nc = -(-height // t), -(-width // t)
    tiles = [
        jnp.pad(c, ((0, nr * t - height), (0, nc * t - width)), mode="edge")
        .reshape(nr, t, nc, t)
        .transpose(0, 2, 1, 3)
        .reshape(nr * nc, t * t)
        for c in dirs
    ]
    n, q = tiles[0].shape
    r_lo = np.repeat(np.arange(nr) * t, nc).astype(np.float32)  # first pixel row of each tile
    c_lo = np.tile(np.arange(nc) * t, nr).astype(np.float32)
    best = jnp.full((n, q), jnp.inf, tiles[0].dtype)
    best_id = jnp.full((n, q), -1, jnp.int32)
    for gtype, ids in cands.items():
        xmat, lpnt, size = _type_geoms(mjx_model, data, origin, ids)
        g = len(ids)
        ids_j = jnp.asarray(ids, jnp.int32)
        vis = _dyn_visible(mjx_model, ids) if not static_alpha else jnp.ones(g, bool)
        if gtype == GeomType.PLANE:  # unbounded: every tile
            b = lambda x: jnp.broadcast_to(x, (n,) + x.shape)
            dirs_c = [c[:, None, :] for c in tiles]  # 3 x [N, 1, Q]
            dist = _type_dist(gtype, b(xmat), b(lpnt), b(size), dirs_c, config.method)
            dist = jnp.where(vis[None, :, None], dist, jnp.inf)  # [N, G, Q]
            best, best_id = _merge(best, best_id, dist, lambda k, ids_j=ids_j: ids_j[k], axis=1)
            continue
        rmin, rmax, cmin, cmax, behind = _pixel_bbox(
            mjx_model, data, camera_id, height, width, gtype, ids
        )
        m = _BBOX_MARGIN
        cand = (
            (rmax[None] >= r_lo[:, None] - m)
            & (rmin[None] <= r_lo[:, None] + t - 1 + m)
            & (cmax[None] >= c_lo[:, None] - m)
            & (cmin[None] <= c_lo[:, None] + t - 1 + m)
            & ~behind[None]
            & vis[None]
        )  # [N, G]
        # candidate (tile, geom) pairs in row-major order: by tile, then by geom id
        cum = jnp.cumsum(cand.reshape(-1).astype(jnp.int32))  # [N * G]
        total = cum[-1]
        s = max(1, min(n * g, int(np.ceil(config.pairs_per_tile * n))))  # pairs per pass
        n_pass = (total + s - 1) // s

        def one_pass(
            j,
            carry,
            gtype=gtype,
            xmat=xmat,
            lpnt=lpnt,
            size=size,
            cum=cum,
            total=total,
            s=s,
            ids_j=ids_j,
            g=g,
        ):
            rank = j * s + jnp.arange(s)  # [S] ranks of this pass's pairs
            flat = jnp.minimum(jnp.searchsorted(cum, rank + 1, side="left"), n * g - 1)
            tile, geom = flat // g, flat % g  # [S]
            dirs_c = [c[tile][:, None, :] for c in tiles]  # 3 x [S, 1, Q]
            dist = _type_dist(
                gtype,
                xmat[geom][:, None],
                lpnt[geom][:, None],
                size[geom][:, None],
                dirs_c,
                config.method,
            )[:, 0]  # [S, Q]
            dist = jnp.where((rank < total)[:, None], dist, jnp.inf)
            # per tile: nearest distance, then the lowest geom id at it (= mjx.ray's argmin)
            d_min = jnp.full((n, q), jnp.inf, dist.dtype).at[tile].min(dist)
            gid = jnp.where(
                jnp.isfinite(dist) & (dist == d_min[tile]),
                ids_j[geom][:, None],
                np.iinfo(np.int32).max,
            )
            id_min = jnp.full((n, q), np.iinfo(np.int32).max, jnp.int32).at[tile].min(gid)
            best, best_id = carry
            closer = d_min < best  # strict: earlier passes hold lower ids of the same tile
            return jnp.where(closer, d_min, best), jnp.where(closer, id_min, best_id)

        best, best_id = jax.lax.fori_loop(0, n_pass, one_pass, (best, best_id))
    untile = lambda x: (
        x.reshape(nr, nc, t, t).transpose(0, 2, 1, 3).reshape(nr * t, nc * t)[:height, :width]
    )
    best, best_id = untile(best), untile(best_id)
    hit = jnp.isfinite(best)
    return jnp.where(hit, best, -1.0), jnp.where(hit, best_id, -1)
