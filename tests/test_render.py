"""Tests of the jitted ray-cast renderer (envs/render/) against native MuJoCo + NumPy.

Own small scene (plane floor, box table, boxes, capsules, a sphere, an ellipsoid, materials, a
fixed camera and a camera on a moving body). Shapes are small; jitted functions are shared through
module-scoped fixtures.
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs import render as R
from envs.render import intersect, native

SCENE_XML = """
<mujoco model="render_test">
  <asset>
    <material name="blue" rgba="0.1 0.2 0.9 1"/>
    <material name="ghost" rgba="1 1 1 0"/>
  </asset>
  <default><geom contype="0" conaffinity="0"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" rgba="0.6 0.6 0.6 1"/>
    <geom name="table" type="box" pos="0 0 0.4" size="0.5 0.4 0.02" rgba="0.7 0.5 0.3 1"/>
    <geom name="red" type="box" pos="0.1 0.05 0.45" size="0.03 0.03 0.03" rgba="1 0 0 1"/>
    <geom name="bluebox" type="box" pos="-0.2 0.15 0.46" size="0.04 0.02 0.04" euler="0 0 30"
          material="blue"/>
    <geom name="ball" type="sphere" pos="0.25 -0.2 0.47" size="0.05" rgba="0 1 0 1"/>
    <geom name="pill" type="capsule" fromto="-0.3 -0.25 0.45 -0.1 -0.2 0.47" size="0.025"
          rgba="1 1 0 1"/>
    <geom name="egg" type="ellipsoid" pos="0.0 0.25 0.47" size="0.06 0.04 0.03" rgba="1 0 1 1"/>
    <geom name="invisible" type="box" pos="0.1 0.05 0.55" size="0.05 0.05 0.05" material="ghost"/>
    <camera name="front" pos="0 -1.2 1.1" xyaxes="1 0 0 0 0.6 0.8" fovy="45"/>
    <body name="arm" pos="0 0 0.9">
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <joint name="pitch" type="hinge" axis="1 0 0"/>
      <joint name="slide" type="slide" axis="1 0 0"/>
      <geom name="link" type="capsule" fromto="0 0 0 0 0 0.2" size="0.02" rgba="0.3 0.3 0.3 1"/>
      <geom name="hand" type="box" pos="0 0 -0.03" size="0.03 0.03 0.01" rgba="0.2 0.2 0.2 1"
            group="2"/>
      <geom name="finger" type="capsule" fromto="0.02 0 -0.03 0.02 0 -0.08" size="0.006"
            rgba="0.9 0.9 0.9 1" group="1"/>
      <camera name="wrist" pos="0 0 -0.03" fovy="60"/>  <!-- inside the hand box -->
    </body>
  </worldbody>
</mujoco>
"""

QPOS = np.array([0.3, 0.25, 0.05])  # wrist camera turned and tilted: sees table, objects, finger
H, W = 24, 20  # non-square, not a multiple of the tile size (exercises aspect ratio and padding)
HIDE_HAND = (1, 1, 0, 1, 1, 1)


@pytest.fixture(scope="module")
def scene():
    m = mujoco.MjModel.from_xml_string(SCENE_XML)
    d = mujoco.MjData(m)
    d.qpos[:] = QPOS
    mujoco.mj_forward(m, d)
    mm = mjx.put_model(m)
    return m, d, mm, mjx.put_data(m, d)


@pytest.fixture(scope="module")
def jit_cast():
    """One jitted (rays + cast) per (camera, h, w, geomgroup, config): (origin, dirs, depth, id)."""
    cache = {}

    def get(mm, cam, h, w, geomgroup=None, config=R.DEFAULT_CAST):
        key = (cam, h, w, geomgroup, config)
        if key not in cache:

            def f(dd):
                o, dirs = R.camera_rays(mm, dd, cam, h, w)
                dep, gid = R.cast_camera(mm, dd, cam, h, w, geomgroup=geomgroup, config=config)
                return o, dirs, dep, gid

            cache[key] = jax.jit(f)
        return cache[key]

    return get


def _numpy_rays(d, m, cam, h, w):
    """Plain-loop NumPy pixel rays from native cam_xpos / cam_xmat / cam_fovy."""
    t = np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    R_ = d.cam_xmat[cam].reshape(3, 3)
    out = np.zeros((h, w, 3))
    for r in range(h):
        for c in range(w):
            x = ((c + 0.5) / w * 2 - 1) * t * w / h
            y = (1 - (r + 0.5) / h * 2) * t
            v = R_ @ np.array([x, y, -1.0])
            out[r, c] = v / np.linalg.norm(v)
    return d.cam_xpos[cam].copy(), out


def _check_vs_native(m, d, o, dirs, dep, gid, geomgroup=None):
    nd, ng = native.native_cast(m, d, o, dirs, geomgroup)
    dep, gid = np.asarray(dep), np.asarray(gid)
    same = gid == ng
    assert same.mean() >= 0.999, f"geom ids agree on {same.mean():.4f} of pixels"
    # any disagreement must be a tie (coincident surfaces at the same distance)
    assert np.all(native.native_tie(m, d, o, dirs, np.where(same, -1, gid), nd)[~same])
    hit = ng >= 0
    np.testing.assert_array_equal(dep[~hit], -1.0)
    np.testing.assert_allclose(dep[hit], nd[hit], rtol=1e-4)
    return ng


def test_camera_rays_match_numpy(scene):
    m, d, mm, md = scene
    for cam in range(m.ncam):
        o, dirs = jax.jit(lambda dd, cam=cam: R.camera_rays(mm, dd, cam, H, W))(md)
        o_np, dirs_np = _numpy_rays(d, m, cam, H, W)
        np.testing.assert_allclose(np.asarray(o), o_np, atol=1e-6)
        np.testing.assert_allclose(np.asarray(dirs), dirs_np, atol=2e-6)
        # camera looks along its -z: the centre ray is close to -z of cam_xmat (even H and W)
        centre = np.asarray(dirs)[H // 2 - 1 : H // 2 + 1, W // 2 - 1 : W // 2 + 1].mean((0, 1))
        assert centre @ -d.cam_xmat[cam].reshape(3, 3)[:, 2] > 0.99


@pytest.mark.parametrize(
    "cam,config",
    [
        (0, R.CastConfig()),
        (0, R.CastConfig(tile=None)),
        (0, R.CastConfig(tile=4, pairs_per_tile=0.3)),
        (1, R.CastConfig()),
        (1, R.CastConfig(tile=None)),
    ],
    ids=["fixed-tiled", "fixed-dense", "fixed-tile4-small-passes", "moving-tiled", "moving-dense"],
)
def test_cast_matches_native(scene, jit_cast, cam, config):
    m, d, mm, md = scene
    group = HIDE_HAND if cam == 1 else None  # the wrist camera sits inside the hand
    o, dirs, dep, gid = jit_cast(mm, cam, H, W, group, config)(md)
    ng = _check_vs_native(m, d, o, dirs, dep, gid, group)
    assert len(np.unique(ng)) >= 3  # the view is not trivial
    if cam == 0:
        assert (ng == -1).any()  # some sky


def test_mjx_routines_reference_path(scene, jit_cast):
    """cast with mjx.ray's own vmapped routines (method="mjx") = the fast path = native."""
    m, d, mm, md = scene
    _, _, dep_ref, gid_ref = jit_cast(mm, 0, H, W, config=R.CastConfig(tile=None, method="mjx"))(md)
    o, dirs, dep, gid = jit_cast(mm, 0, H, W)(md)
    np.testing.assert_array_equal(np.asarray(gid), np.asarray(gid_ref))
    np.testing.assert_allclose(np.asarray(dep), np.asarray(dep_ref), rtol=1e-5)
    _check_vs_native(m, d, o, dirs, dep_ref, gid_ref)


def test_soa_routines_equal_mjx_routines():
    """Structure-of-arrays intersection = mujoco.mjx._src.ray._ray_* on random rays, all types.

    Origins inside and outside the geoms, axis-parallel directions (safe_div paths), and planes
    both finite and infinite."""
    rng = np.random.default_rng(0)
    n_geom, n_ray = 7, 400
    size = rng.uniform(0.05, 0.5, (n_geom, 3)).astype(np.float32)
    size[0, :2] = 0.0  # an infinite plane
    pnt = rng.uniform(-0.8, 0.8, (n_geom, 3)).astype(np.float32)
    pnt[1] *= 0.05  # origin (nearly) inside the geom
    vec = rng.normal(size=(n_ray, 3))
    vec[:40, 0] = 0.0
    vec[40:80, 1:] = 0.0
    vec[80:100, :2] = 0.0
    vec = (vec / np.linalg.norm(vec, axis=1, keepdims=True)).astype(np.float32)
    lvec = np.broadcast_to(vec, (n_geom, n_ray, 3))
    for gtype in intersect._HIT_FUNC:
        ref = intersect._type_dist_mjx(
            intersect._RAY_FUNC[gtype], jnp.asarray(size), jnp.asarray(pnt), jnp.asarray(lvec)
        )
        sz = [jnp.asarray(size[:, i, None]) for i in range(3)]
        p = [jnp.asarray(pnt[:, i, None]) for i in range(3)]
        got = intersect._HIT_FUNC[gtype](sz, p, [jnp.asarray(lvec[..., i]) for i in range(3)])
        ref, got = np.asarray(ref), np.asarray(got)
        np.testing.assert_array_equal(np.isinf(got), np.isinf(ref), err_msg=str(gtype))
        fin = np.isfinite(ref)
        assert fin.sum() > 50, gtype
        # float32 rounding differs by summation order; grazing rays (near-double roots) amplify it
        np.testing.assert_allclose(got[fin], ref[fin], rtol=1e-4, atol=1e-6, err_msg=str(gtype))


@pytest.fixture(scope="module")
def front64(scene):
    """render() of the fixed camera at 64 x 64, plus its rays: (rgb, depth, geom_id, dirs)."""
    m, d, mm, md = scene
    rgb, dep, gid = jax.jit(lambda dd: R.render(mm, dd, 0, 64, 64))(md)
    _, dirs = R.camera_rays(mm, md, 0, 64, 64)
    return np.asarray(rgb), np.asarray(dep), np.asarray(gid), np.asarray(dirs)


def test_picture_red_box_where_projected(scene, front64):
    """The red box's projected centre (NumPy pinhole model of the MuJoCo camera) is red."""
    m, d, mm, md = scene
    h = w = 64
    rgb, dep, gid, _ = front64
    assert rgb.shape == (h, w, 3) and rgb.dtype == np.uint8
    assert gid.dtype == np.int32 and np.asarray(dep).dtype == np.float32
    red = m.geom("red").id
    # pinhole: camera-frame point (x, y, z) -> column f x / -z + w/2, row h/2 - f y / -z
    p = d.cam_xmat[0].reshape(3, 3).T @ (d.geom_xpos[red] - d.cam_xpos[0])
    f = (h / 2) / np.tan(np.deg2rad(m.cam_fovy[0]) / 2)
    col, row = f * p[0] / -p[2] + w / 2, h / 2 - f * p[1] / -p[2]
    r, c = int(row), int(col)
    assert gid[r, c] == red
    assert rgb[r, c, 0] > 2 * max(rgb[r, c, 1], rgb[r, c, 2], 10)
    rows, cols = np.nonzero(gid == red)
    assert abs(rows.mean() + 0.5 - row) < 2.0 and abs(cols.mean() + 0.5 - col) < 2.0
    # the table is below the box in the picture (row 0 = top), the sky above everything
    assert gid[min(r + 8, h - 1), c] == m.geom("table").id
    np.testing.assert_array_equal(rgb[0, 0], np.round(np.array(R.DEFAULT_SHADING.background) * 255))
    assert gid[0, 0] == -1
    # material colour used for the blue box (geom rgba left at its default)
    blue = gid == m.geom("bluebox").id
    assert blue.any() and np.all(rgb[blue][:, 2] > rgb[blue][:, 0])


def test_shading_matches_lambert_on_flat_floor(scene, front64):
    """Depth-gradient normals on the floor (plane z=0) give n = +z: Lambert by hand."""
    m, d, mm, md = scene
    rgb, dep, gid, dirs = front64
    floor = m.geom("floor").id
    inner = np.zeros_like(gid, bool)
    inner[1:-1, 1:-1] = (
        (gid[1:-1, 1:-1] == floor)
        & (gid[:-2, 1:-1] == floor)
        & (gid[2:, 1:-1] == floor)
        & (gid[1:-1, :-2] == floor)
        & (gid[1:-1, 2:] == floor)
    )
    assert inner.sum() > 20
    s = R.DEFAULT_SHADING
    sun = np.array(s.sun_dir) / np.linalg.norm(s.sun_dir)
    n = np.array([0.0, 0.0, 1.0])
    light = s.ambient + s.headlight * np.maximum(0, -dirs @ n) + s.sun * max(0.0, n @ sun)
    want = np.clip(m.geom_rgba[floor, :3][None, None] * light[..., None], 0, 1) * 255
    np.testing.assert_allclose(rgb[inner].astype(float), want[inner], atol=1.01)
    # a curved surface is not flat-shaded
    ball = gid == m.geom("ball").id
    assert ball.sum() >= 4 and np.ptp(rgb[ball][:, 1]) > 10


def test_geomgroup_hides_hand(scene, jit_cast):
    m, d, mm, md = scene
    hand, finger = m.geom("hand").id, m.geom("finger").id
    _, _, _, gid_all = jit_cast(mm, 1, H, W)(md)
    assert (np.asarray(gid_all) == hand).mean() > 0.5  # the wrist camera sits in the hand
    o, dirs, dep, gid = jit_cast(mm, 1, H, W, geomgroup=HIDE_HAND)(md)
    gid = np.asarray(gid)
    assert not (gid == hand).any() and (gid == finger).any()
    _check_vs_native(m, d, o, dirs, dep, gid, geomgroup=HIDE_HAND)


def test_alpha_zero_geoms_invisible(scene, jit_cast):
    m, d, mm, md = scene
    ghost = m.geom("invisible").id  # a box just above the red one, material alpha 0
    for cam, group in ((0, None), (1, HIDE_HAND)):
        for cfg in (R.CastConfig(), R.CastConfig(tile=None)):
            gid = np.asarray(jit_cast(mm, cam, H, W, group, cfg)(md)[3])
            assert not (gid == ghost).any()
    # traced model colours (mjx_model as a jit argument): alpha is masked per ray instead
    _, gid_t = jax.jit(lambda mm_, dd: R.cast_camera(mm_, dd, 0, H, W))(mm, md)
    _, _, _, gid = jit_cast(mm, 0, H, W)(md)
    np.testing.assert_array_equal(np.asarray(gid_t), np.asarray(gid))


def test_vmap_batch_equals_one_by_one(scene, jit_cast):
    """vmap over environments (different arm poses) of render_cameras = single casts + shading."""
    m, d, mm, md = scene
    qs = np.array([QPOS, [-0.4, 0.35, -0.1], [1.2, 0.1, 0.2]])
    datas = []
    for q in qs:
        dd = mujoco.MjData(m)
        dd.qpos[:] = q
        mujoco.mj_forward(m, dd)
        datas.append(mjx.put_data(m, dd))
    batch = jax.tree.map(lambda *x: jnp.stack(x), *datas)
    groups = (None, HIDE_HAND)
    rgb_b, dep_b, gid_b = jax.jit(
        jax.vmap(lambda dd: R.render_cameras(mm, dd, (0, 1), H, W, groups))
    )(batch)
    assert rgb_b.shape == (3, 2, H, W, 3) and dep_b.shape == (3, 2, H, W)
    shade = jax.jit(lambda o, dirs, dep, gid: R.shade(mm, o, dirs, dep, gid))
    for i, dd in enumerate(datas):
        for cam in (0, 1):
            o, dirs, dep, gid = jit_cast(mm, cam, H, W, groups[cam])(dd)
            np.testing.assert_array_equal(np.asarray(gid_b[i, cam]), np.asarray(gid))
            np.testing.assert_allclose(np.asarray(dep_b[i, cam]), np.asarray(dep), rtol=1e-6)
            rgb = np.asarray(shade(o, dirs, dep, gid)).astype(int)
            assert np.abs(np.asarray(rgb_b[i, cam]).astype(int) - rgb).max() <= 1
    # the moving camera really moved
    assert not np.array_equal(np.asarray(gid_b[0, 1]), np.asarray(gid_b[2, 1]))


def test_model_without_material_renders():
    """mjx.ray crashes on a model without any <material> (SPEC §9); the renderer does not."""
    xml = """<mujoco><worldbody><geom type="plane" size="1 1 .1"/>
      <geom type="sphere" pos="0 0 0.2" size="0.1" rgba="1 0 0 1"/>
      <camera pos="0 0 1"/></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    mm = mjx.put_model(m)
    rgb, dep, gid = jax.jit(lambda dd: R.render(mm, dd, 0, 9, 9, config=R.CastConfig(tile=4)))(
        mjx.put_data(m, d)
    )
    assert np.asarray(gid)[4, 4] == 1 and np.asarray(gid)[0, 0] == 0
    np.testing.assert_allclose(float(dep[4, 4]), 0.7, rtol=1e-5)  # centre ray: 1 - 0.2 - 0.1


def test_bad_input(scene):
    m, d, mm, md = scene
    with pytest.raises(ValueError, match="camera_id"):
        R.camera_rays(mm, md, 5, 8, 8)
    with pytest.raises(TypeError, match="camera_id"):
        R.camera_rays(mm, md, "front", 8, 8)
    with pytest.raises(ValueError, match="height"):
        R.render(mm, md, 0, 0, 8)
    with pytest.raises(ValueError, match="geomgroup"):
        R.render(mm, md, 0, 8, 8, geomgroup=(1, 1, 1))
    with pytest.raises(ValueError, match="tile"):
        R.cast_camera(mm, md, 0, 8, 8, config=R.CastConfig(tile=0))
    with pytest.raises(ValueError, match="method"):
        R.cast_rays(mm, md, jnp.zeros(3), jnp.ones((2, 3)), method="fast")
    with pytest.raises(ValueError, match="geomgroups"):
        R.render_cameras(mm, md, (0, 1), 8, 8, [None])
    cyl = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="cylinder" size=".1 .1" contype="0" conaffinity="0"/>'
        '<geom type="cylinder" size=".1 .1" group="3" contype="0" conaffinity="0"/>'
        '<camera pos="0 0 1"/></worldbody></mujoco>'
    )
    cm = mjx.put_model(cyl)
    with pytest.raises(ValueError, match="cannot intersect"):
        R.visible_geoms(cm)  # both cylinders visible
    with pytest.raises(ValueError, match="cannot intersect"):
        R.visible_geoms(cm, (1, 1, 1, 0, 1, 1))  # the group-0 one still visible
    assert R.visible_geoms(cm, (0, 1, 1, 0, 1, 1)) == {}  # both hidden: nothing to draw


def test_nan_state_renders_background_not_garbage(scene, jit_cast):
    """A diverged state (NaN poses) must not hang or poison other pixels: NaN geoms are missed,
    a NaN camera sees nothing (depth -1, id -1)."""
    m, d, mm, md = scene
    red = m.geom("red").id
    bad_geom = md.replace(geom_xpos=md.geom_xpos.at[red].set(jnp.nan))
    for cfg in (R.CastConfig(), R.CastConfig(tile=None)):
        _, _, dep, gid = jit_cast(mm, 0, H, W, None, cfg)(bad_geom)
        _, _, dep0, gid0 = jit_cast(mm, 0, H, W, None, cfg)(md)
        assert not (np.asarray(gid) == red).any() and np.isfinite(np.asarray(dep)).all()
        keep = np.asarray(gid0) != red  # the other boxes are still there
        np.testing.assert_array_equal(np.asarray(gid)[keep], np.asarray(gid0)[keep])
    bad_cam = md.replace(cam_xpos=md.cam_xpos.at[0].set(jnp.nan))
    _, _, dep, gid = jit_cast(mm, 0, H, W)(bad_cam)
    np.testing.assert_array_equal(np.asarray(gid), -1)
    np.testing.assert_array_equal(np.asarray(dep), -1.0)
