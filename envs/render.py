"""Jittable ray-cast camera renderer on top of `mujoco.mjx.ray` (SPEC §4, §9; issue 3).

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
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import ray as mjx_ray
from mujoco.mjx._src.types import GeomType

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
    "native_cast",
    "native_tie",
]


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

# Geom types the renderer intersects. Cylinders are not handled by mjx.ray (SPEC §9); meshes and
# height fields are not supported here: such geoms raise unless hidden (alpha 0 or geomgroup).
_RAY_FUNC = {
    GeomType.PLANE: mjx_ray._ray_plane,
    GeomType.SPHERE: mjx_ray._ray_sphere,
    GeomType.CAPSULE: mjx_ray._ray_capsule,
    GeomType.ELLIPSOID: mjx_ray._ray_ellipsoid,
    GeomType.BOX: mjx_ray._ray_box,
}

# MJCF default geom rgba: a geom rgba different from it overrides the material's (MJCF reference).
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)


# ----------------------------------------------------------------------------------------------
# Argument checks (static: run at trace time)


def _check_camera(mjx_model, camera_id, height, width) -> int:
    if isinstance(camera_id, (bool, np.bool_)) or not isinstance(camera_id, (int, np.integer)):
        raise TypeError(f"camera_id must be a Python int, got {type(camera_id).__name__}")
    ncam = int(np.shape(mjx_model.cam_fovy)[0])
    if not 0 <= int(camera_id) < ncam:
        raise ValueError(f"camera_id={camera_id} out of range: the model has {ncam} camera(s)")
    for name, v in (("height", height), ("width", width)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    sensorsize = np.asarray(mjx_model.cam_sensorsize)[camera_id]
    if np.any(sensorsize > 0):
        raise NotImplementedError(
            f"camera {camera_id} uses sensorsize/focal intrinsics; only fovy cameras are supported"
        )
    return int(camera_id)


def _check_geomgroup(geomgroup) -> np.ndarray | None:
    if geomgroup is None:
        return None
    g = np.asarray(geomgroup)
    if g.shape != (mujoco.mjNGROUP,) or not np.all((g == 0) | (g == 1)):
        raise ValueError(
            f"geomgroup must be None or {mujoco.mjNGROUP} entries of 0/1, got {geomgroup!r}"
        )
    return g.astype(bool)


def _concrete(x) -> np.ndarray | None:
    """x as numpy if it is a concrete (not traced) array, else None."""
    try:
        return np.asarray(x)
    except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
        return None


def visible_geoms(mjx_model, geomgroup=None) -> dict[int, np.ndarray]:
    """Static candidate geoms per type: {GeomType: geom ids [G_t]} (as `mjx.ray` filters them).

    A geom is a candidate when its group is enabled in `geomgroup` (None: all groups) and, if the
    model's colours are concrete (not traced), its rgba / material alpha is not 0 (traced colours
    are masked per ray instead, see `cast_rays`). Raises ValueError for a candidate geom of an
    unsupported type (cylinder, mesh, height field): hide it or use a box/capsule/ellipsoid.
    """
    group = _check_geomgroup(geomgroup)
    gtype = np.asarray(mjx_model.geom_type)
    keep = np.ones(gtype.shape, bool)
    if group is not None:
        keep &= group[np.clip(np.asarray(mjx_model.geom_group), 0, mujoco.mjNGROUP - 1)]
    alpha = _static_alpha(mjx_model)
    if alpha is not None:
        keep &= alpha != 0
    bad = np.nonzero(keep & ~np.isin(gtype, [int(t) for t in _RAY_FUNC]))[0]
    if bad.size:
        raise ValueError(
            f"geom ids {bad.tolist()} have types {sorted(set(gtype[bad].tolist()))} that the "
            "renderer cannot intersect (only plane, sphere, capsule, ellipsoid, box; SPEC §9): "
            "give them alpha 0 or hide their group with geomgroup"
        )
    out = {t: np.nonzero(keep & (gtype == int(t)))[0] for t in _RAY_FUNC}
    return {t: ids for t, ids in out.items() if ids.size}


def _static_alpha(mjx_model) -> np.ndarray | None:
    rgba = _concrete(mjx_model.geom_rgba)
    matid = _concrete(mjx_model.geom_matid)
    mat_rgba = _concrete(mjx_model.mat_rgba)
    if rgba is None or matid is None or mat_rgba is None:
        return None
    alpha = rgba[:, 3].copy()
    if mat_rgba.shape[0]:
        has = matid >= 0
        alpha[has] = mat_rgba[matid[has], 3]
    return alpha


def _dyn_visible(mjx_model, ids: np.ndarray) -> jax.Array:
    """bool [G]: rgba / material alpha != 0 for geoms `ids` (mjx.ray's `geom_filter_dyn`)."""
    rgba_a = mjx_model.geom_rgba[ids, 3]
    if np.shape(mjx_model.mat_rgba)[0] == 0:  # no materials: mjx.ray would crash here (SPEC §9)
        return rgba_a != 0
    matid = mjx_model.geom_matid[ids]
    mat_a = mjx_model.mat_rgba[jnp.maximum(matid, 0), 3]
    return jnp.where(matid >= 0, mat_a != 0, rgba_a != 0)


def geom_colors(mjx_model) -> jax.Array:
    """f32[ngeom, 3]: display colour of each geom (material rgba unless the geom rgba is set)."""
    rgba = jnp.asarray(mjx_model.geom_rgba)
    if np.shape(mjx_model.mat_rgba)[0] == 0:
        return rgba[:, :3]
    matid = jnp.asarray(mjx_model.geom_matid)
    mat = jnp.asarray(mjx_model.mat_rgba)[jnp.maximum(matid, 0)]
    is_default = jnp.all(rgba == _DEFAULT_RGBA, axis=-1)
    use_mat = (matid >= 0) & is_default
    return jnp.where(use_mat[:, None], mat, rgba)[:, :3]


# ----------------------------------------------------------------------------------------------
# Rays


def _image_plane(half_h, height, width):
    """Image-plane coordinates of pixel centres at z = -1: x [1, W], y [H, 1] (row 0 = top)."""
    u = (2.0 * (np.arange(width) + 0.5) / width - 1.0).astype(np.float32)  # [W] left -> right
    v = (1.0 - 2.0 * (np.arange(height) + 0.5) / height).astype(np.float32)  # [H] top -> bottom
    return u[None, :] * (half_h * (width / height)), v[:, None] * half_h


def _half_height(mjx_model, camera_id):
    """tan(fovy / 2): half height of the image plane at unit distance."""
    return jnp.tan(jnp.deg2rad(mjx_model.cam_fovy[camera_id]) / 2)


def _rays_local_soa(mjx_model, camera_id, height, width):
    """Camera-frame unit ray components (x, y, z), each broadcastable to [H, W]."""
    camera_id = _check_camera(mjx_model, camera_id, height, width)
    x, y = _image_plane(_half_height(mjx_model, camera_id), height, width)
    inv = jax.lax.rsqrt(x * x + y * y + 1.0)  # [H, W]
    return x * inv, y * inv, -inv


def _rays_soa(mjx_model, data, camera_id, height, width):
    """World-frame rays as components: origin f32[3], [dx, dy, dz] each f32[H, W]."""
    lx, ly, lz = _rays_local_soa(mjx_model, camera_id, height, width)
    r = data.cam_xmat[camera_id]
    dirs = [r[i, 0] * lx + r[i, 1] * ly + r[i, 2] * lz for i in range(3)]
    return data.cam_xpos[camera_id], dirs


def camera_rays_local(mjx_model, camera_id: int, height: int, width: int) -> jax.Array:
    """Unit ray directions in the CAMERA frame, f32[H, W, 3] (looks along -z, x right, y up).

    Pixel (r, c) goes through the pixel centre: x = (2(c+0.5)/W - 1) tan(fovy/2) W/H,
    y = (1 - 2(r+0.5)/H) tan(fovy/2), z = -1 (row 0 = top), then normalized.
    """
    comps = _rays_local_soa(mjx_model, camera_id, height, width)
    return jnp.stack([jnp.broadcast_to(c, (height, width)) for c in comps], axis=-1)


def camera_rays(mjx_model, data, camera_id: int, height: int, width: int):
    """Rays of camera `camera_id` in the world frame.

    Returns (origin f32[3], directions f32[H, W, 3]): origin = data.cam_xpos[camera_id], unit
    directions = data.cam_xmat[camera_id] @ `camera_rays_local` (row 0 = top of the picture).
    """
    origin, dirs = _rays_soa(mjx_model, data, camera_id, height, width)
    return origin, jnp.stack(dirs, axis=-1)


# ----------------------------------------------------------------------------------------------
# Ray-geom intersection, structure-of-arrays form
#
# The functions below are `mujoco.mjx._src.ray._ray_*` (which follow MuJoCo's engine_ray.c) with
# the same formulas and the same degenerate-case handling, rewritten on separate x/y/z component
# arrays. Arguments broadcast: size / pnt components are per geom (e.g. [G, 1]) and direction
# components per geom x ray (e.g. [G, P]). vmapping mjx's routines over pixels makes XLA work on
# [..., 3] minor axes and gathers (the box face table), ~10x slower on CPU; the equivalence to
# the mjx routines is a test (tests/test_render.py).

_MINVAL = mujoco.mjMINVAL


def _safe_div(num, den):
    return num / (den + _MINVAL * (den == 0))  # = mjx math.safe_div


def _quad(a, b, c):
    """Both roots of a x^2 + 2 b x + c = 0, inf where absent or negative (mjx `_ray_quad`)."""
    det = b * b - a * c
    det_2 = jnp.sqrt(jnp.maximum(det, 0))
    x0, x1 = _safe_div(-b - det_2, a), _safe_div(-b + det_2, a)
    bad = det < _MINVAL
    return jnp.where(bad | (x0 < 0), jnp.inf, x0), jnp.where(bad | (x1 < 0), jnp.inf, x1)


def _hit_plane(size, p, v):
    x = -_safe_div(p[2], v[2])
    valid = (v[2] <= -_MINVAL) & (x >= 0)  # front face only
    for i in (0, 1):  # only within the rendered rectangle (size <= 0: infinite)
        valid &= (size[i] <= 0) | (jnp.abs(p[i] + x * v[i]) <= size[i])
    return jnp.where(valid, x, jnp.inf)


def _hit_sphere(size, p, v):
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    vp = v[0] * p[0] + v[1] * p[1] + v[2] * p[2]
    pp = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
    x0, x1 = _quad(vv, vp, pp - size[0] * size[0])
    return jnp.where(jnp.isinf(x0), x1, x0)


def _hit_capsule(size, p, v):
    r, h = size[0], size[1]
    # cylinder round side, between the flat sides
    x0, x1 = _quad(
        v[0] * v[0] + v[1] * v[1], v[0] * p[0] + v[1] * p[1], p[0] * p[0] + p[1] * p[1] - r * r
    )
    x = jnp.where(jnp.isinf(x0), x1, x0)
    x = jnp.where(jnp.abs(p[2] + x * v[2]) <= h, x, jnp.inf)
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    for top in (True, False):  # half-sphere caps at z = +h (top) and z = -h (bottom)
        dz = p[2] - h if top else p[2] + h
        b = v[0] * p[0] + v[1] * p[1] + v[2] * dz
        c = p[0] * p[0] + p[1] * p[1] + dz * dz - r * r
        for xi in _quad(vv, b, c):
            z = p[2] + xi * v[2]
            on_cap = z >= h if top else z <= -h
            x = jnp.where(on_cap & (xi < x), xi, x)
    return x


def _hit_ellipsoid(size, p, v):
    s = [_safe_div(1, size[i] * size[i]) for i in range(3)]
    sv = [s[i] * v[i] for i in range(3)]
    a = sv[0] * v[0] + sv[1] * v[1] + sv[2] * v[2]
    b = sv[0] * p[0] + sv[1] * p[1] + sv[2] * p[2]
    c = s[0] * p[0] * p[0] + s[1] * p[1] * p[1] + s[2] * p[2] * p[2] - 1
    x0, x1 = _quad(a, b, c)
    return jnp.where(jnp.isinf(x0), x1, x0)


_BOX_FACES = ((1, 2), (0, 2), (0, 1))  # the two in-face axes of the faces normal to x, y, z


def _hit_box(size, p, v):
    best = None
    for i, (j, k) in enumerate(_BOX_FACES):
        for x in (_safe_div(size[i] - p[i], v[i]), -_safe_div(size[i] + p[i], v[i])):
            valid = (jnp.abs(p[j] + x * v[j]) <= size[j]) & (jnp.abs(p[k] + x * v[k]) <= size[k])
            x = jnp.where(valid & (x >= 0), x, jnp.inf)
            best = x if best is None else jnp.minimum(best, x)
    return best


_HIT_FUNC = {
    GeomType.PLANE: _hit_plane,
    GeomType.SPHERE: _hit_sphere,
    GeomType.CAPSULE: _hit_capsule,
    GeomType.ELLIPSOID: _hit_ellipsoid,
    GeomType.BOX: _hit_box,
}


# ----------------------------------------------------------------------------------------------
# Ray casting


def _type_dist_mjx(fn, size, lpnt, lvec):
    """[..., G, P] distances with mjx's own routine vmapped over (tiles,) geoms, rays (reference)."""
    f = jax.vmap(fn, in_axes=(None, None, 0))  # over rays
    for _ in range(lpnt.ndim - 1):  # over geoms (and tiles)
        f = jax.vmap(f)
    return f(size, lpnt, lvec)


def _local_dirs(xmat, dirs):
    """Directions in geom frames, component-wise: 3 x [..., G, P] = xmat^T @ dirs.

    xmat: [..., G, 3, 3] geom rotations; dirs: 3 x [..., 1, P] world-frame components.
    """
    return [
        xmat[..., 0, i, None] * dirs[0]
        + xmat[..., 1, i, None] * dirs[1]
        + xmat[..., 2, i, None] * dirs[2]
        for i in range(3)
    ]


def _type_dist(gtype, xmat, lpnt, size, dirs_c, method):
    """[..., G, P] distances of geoms of one type to rays.

    xmat [..., G, 3, 3], lpnt [..., G, 3] (ray origin in geom frames), size [..., G, 3],
    dirs_c: 3 x [..., 1, P] world-frame direction components.
    """
    if method == "mjx":
        lvec = jnp.stack(_local_dirs(xmat, dirs_c), axis=-1)  # [..., G, P, 3]
        dist = _type_dist_mjx(_RAY_FUNC[gtype], size, lpnt, lvec)
    else:
        sz = [size[..., i, None] for i in range(3)]
        p = [lpnt[..., i, None] for i in range(3)]
        dist = _HIT_FUNC[gtype](sz, p, _local_dirs(xmat, dirs_c))
    # a NaN pose (diverged simulation) is a miss: NaN would win argmin / min and hide other geoms
    return jnp.where(jnp.isnan(dist), jnp.inf, dist)


def _type_geoms(mjx_model, data, origin, ids):
    """Per-geom inputs of one type: xmat [G,3,3], origin in geom frames lpnt [G,3], size [G,3]."""
    xmat = data.geom_xmat[ids]
    lpnt = jnp.einsum("gji,gj->gi", xmat, origin[None] - data.geom_xpos[ids])
    return xmat, lpnt, mjx_model.geom_size[ids]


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


# ----------------------------------------------------------------------------------------------
# Culled casting for camera images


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


# ----------------------------------------------------------------------------------------------
# Public entry points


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


# ----------------------------------------------------------------------------------------------
# Native MuJoCo reference (numpy; for cross-checks in tests and bench/)


def native_cast(mj_model, mj_data, origin, directions, geomgroup=None):
    """`mujoco.mj_multiRay` on the same rays: (dist f64[...], geom_id i32[...]), -1 = no hit.

    mj_data: the native MjData with current poses (after mj_forward / mj_kinematics, or from
    mjx.get_data). directions [..., 3] are normalized here (dist is a distance, as in `render`).
    """
    vec = np.asarray(directions, np.float64).reshape(-1, 3)
    vec = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    group = _check_geomgroup(geomgroup)
    group = None if group is None else group.astype(np.uint8)
    n = vec.shape[0]
    gid = np.zeros(n, np.int32)
    dist = np.zeros(n, np.float64)
    mujoco.mj_multiRay(
        mj_model,
        mj_data,
        np.asarray(origin, np.float64),
        vec.ravel(),
        group,
        1,
        -1,
        gid,
        dist,
        None,
        n,
        mujoco.mjMAXVAL,
    )
    shape = np.shape(directions)[:-1]
    return dist.reshape(shape), gid.reshape(shape)


def native_tie(mj_model, mj_data, origin, directions, geom_id, native_dist, rtol=1e-5):
    """bool[...]: does geom `geom_id` reach the native nearest distance along each ray?

    Where two geoms have coincident surfaces (e.g. abutting boxes with coplanar faces) both are
    at the same distance and float32 vs float64 rounding picks either; such pixels are ties, not
    errors. Uses `mujoco.mju_rayGeom` (float64) on geom_id's pose from mj_data; geom_id -1 gives
    False.
    """
    vec = np.asarray(directions, np.float64).reshape(-1, 3)
    vec = vec / np.linalg.norm(vec, axis=1, keepdims=True)
    gids = np.asarray(geom_id).reshape(-1)
    best = np.asarray(native_dist, np.float64).reshape(-1)
    pnt = np.asarray(origin, np.float64)
    out = np.zeros(gids.shape, bool)
    for i in np.nonzero((gids >= 0) & (best >= 0))[0]:
        g = gids[i]
        x = mujoco.mju_rayGeom(
            mj_data.geom_xpos[g],
            mj_data.geom_xmat[g],
            mj_model.geom_size[g],
            pnt,
            vec[i],
            int(mj_model.geom_type[g]),
        )
        out[i] = x >= 0 and abs(x - best[i]) <= rtol * best[i]
    return out.reshape(np.shape(geom_id))
