"""Ray-geom distances for one geom type, in structure-of-arrays form (docs/RENDER.md).

The `_hit_*` routines are `mujoco.mjx._src.ray._ray_*` (which follow MuJoCo's engine_ray.c) with
the same formulas and degenerate-case handling, rewritten on separate x/y/z component arrays:
vmapping mjx's scalar routines over pixels makes XLA CPU work on [..., 3] minor axes and gathers,
~10x slower. `method="mjx"` runs mjx's own routines (the reference the tests compare with).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from mujoco.mjx._src import ray as mjx_ray
from mujoco.mjx._src.types import GeomType

# Geom types the renderer intersects. Cylinders are not handled by mjx.ray (SPEC §9); meshes and
# height fields are not supported here: such geoms raise unless hidden (alpha 0 or geomgroup).
_RAY_FUNC = {
    GeomType.PLANE: mjx_ray._ray_plane,
    GeomType.SPHERE: mjx_ray._ray_sphere,
    GeomType.CAPSULE: mjx_ray._ray_capsule,
    GeomType.ELLIPSOID: mjx_ray._ray_ellipsoid,
    GeomType.BOX: mjx_ray._ray_box,
}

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
