"""Which geoms the renderer draws and in which colour (static tables, as `mjx.ray` uses them).

Visible geoms follow `mujoco.mj_ray`: geoms whose (material) alpha is 0 are skipped, and an
optional 6-entry 0/1 `geomgroup` mask hides whole groups (e.g. the hand in the wrist camera).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.render.intersect import _RAY_FUNC

# MJCF default geom rgba: a geom rgba different from it overrides the material's (MJCF reference).
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)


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
