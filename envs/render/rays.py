"""Camera rays: one unit ray per pixel centre, in the camera and the world frame.

MuJoCo camera frame: the camera looks along its -z axis, x to the right, y up; `cam_fovy` is the
vertical field of view in degrees. Image row 0 is the TOP of the picture, column 0 the left.
The `_soa` forms return the x / y / z components as separate arrays (the renderer's layout).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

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
