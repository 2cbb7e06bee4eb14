"""Native MuJoCo reference of the renderer's cast (NumPy, float64): `mujoco.mj_multiRay` on the
same rays and a tie test for coincident surfaces. Used by the cross-checks in tests/ and bench/.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.render.geoms import _check_geomgroup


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
