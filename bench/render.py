"""Renderer throughput: jit(vmap(render)) frames/s vs native mj_multiRay on the same rays.

    python bench/render.py [--batch 64] [--size 64] [--repeats 7] [--out bench_render.json]

Per camera, on a batch of scene states: frames/s of the full renderer (rays + culled cast +
shading, `envs.render.render`), of the dense cast (every geom x every pixel, CastConfig(tile=None)),
of both cameras in one `render_cameras` call, and of native `mujoco.mj_multiRay` casting the same
rays in C (one thread, one call per frame), plus geom-id agreement with native. Median over
repeats, all in the same run (SPEC §9: the machine is shared, only same-run ratios are fair).
Scenes: the renderer test scene (tests/test_render.py) and, when `envs.make` exists, the `goal`
scene. `bench_render` is the entry point bench/envs.py can call with any scene.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from envs.xla import set_mjx_flag  # noqa: E402  (SPEC §9: before JAX starts its backend)

set_mjx_flag()

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from envs import render as R  # noqa: E402
from envs.batching import stack_trees  # noqa: E402
from envs.render import native  # noqa: E402


def _median_time(fn, arg, repeats, compile_times=None):
    t0 = time.perf_counter()
    jax.block_until_ready(fn(arg))  # compile + warm up
    if compile_times is not None:
        compile_times.append(time.perf_counter() - t0)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def bench_render(
    mj_model,
    mj_datas,
    *,
    camera_ids,
    geomgroups=None,
    height=64,
    width=64,
    repeats=7,
    mjx_model=None,
    mjx_batch=None,
    config: R.CastConfig = R.DEFAULT_CAST,
) -> dict:
    """Benchmark the renderer on a batch of native states.

    Args:
      mj_model: native MjModel; mj_datas: list of B native MjData (after mj_forward), the batch.
      camera_ids: cameras to render; geomgroups: None or one entry (None / 6-tuple) per camera.
      mjx_model: defaults to mjx.put_model(mj_model).
      mjx_batch: the same B states as batched mjx Data (e.g. `State.data` of a vmapped reset);
        defaults to stacking mjx.put_data of mj_datas.
    Returns:
      {"batch", "height", "width", "cameras": {name: {...frames/s, agreement}}, "both_cameras_fps"}.
    """
    camera_ids = list(camera_ids)
    geomgroups = list(geomgroups) if geomgroups is not None else [None] * len(camera_ids)
    mm = mjx_model if mjx_model is not None else mjx.put_model(mj_model)
    b = len(mj_datas)
    batch = mjx_batch
    if batch is None:
        batch = stack_trees([mjx.put_data(mj_model, d) for d in mj_datas])
    out = {
        "batch": b,
        "height": height,
        "width": width,
        "config": str(config),
        "device": str(jax.devices()[0]),
        "cameras": {},
    }
    for cam, group in zip(camera_ids, geomgroups):
        name = mj_model.camera(cam).name or str(cam)
        full = jax.jit(
            jax.vmap(
                lambda d, cam=cam, group=group: R.render(
                    mm, d, cam, height, width, geomgroup=group, config=config
                )
            )
        )
        dense = jax.jit(
            jax.vmap(
                lambda d, cam=cam, group=group: R.render(
                    mm, d, cam, height, width, geomgroup=group, config=R.CastConfig(tile=None)
                )
            )
        )
        compile_s = []
        t_full = _median_time(full, batch, repeats, compile_s)
        t_dense = _median_time(dense, batch, repeats)
        # native: the same rays (from the JAX camera_rays) cast by mj_multiRay, one frame per call
        rays = jax.jit(jax.vmap(lambda d, cam=cam: R.camera_rays(mm, d, cam, height, width)))
        origins, dirs = (np.asarray(x, np.float64) for x in rays(batch))
        dirs = dirs.reshape(b, -1, 3)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        n = dirs.shape[1]
        gid_n = np.zeros((b, n), np.int32)
        dist_n = np.zeros((b, n))
        g8 = None if group is None else np.asarray(group, np.uint8)
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            for i in range(b):
                mujoco.mj_multiRay(
                    mj_model,
                    mj_datas[i],
                    origins[i],
                    dirs[i].ravel(),
                    g8,
                    1,
                    -1,
                    gid_n[i],
                    dist_n[i],
                    None,
                    n,
                    mujoco.mjMAXVAL,
                )
            ts.append(time.perf_counter() - t0)
        t_native = float(np.median(ts))
        _, dep, gid = full(batch)
        gid = np.asarray(gid).reshape(b, n)
        same = gid == gid_n
        tie = np.zeros_like(same)
        for i in range(b):  # mismatches that are ties between coincident surfaces (float32)
            tie[i] = native.native_tie(
                mj_model, mj_datas[i], origins[i], dirs[i], np.where(same[i], -1, gid[i]), dist_n[i]
            )
        hit = same & (gid >= 0)
        rel = np.abs(np.asarray(dep).reshape(b, n)[hit] - dist_n[hit]) / dist_n[hit]
        out["cameras"][name] = {
            "geomgroup": None if group is None else list(group),
            "render_fps": b / t_full,
            "render_compile_s": compile_s[0],
            "render_dense_fps": b / t_dense,
            "native_multiray_fps_1thread": b / t_native,
            "render_over_native": t_native / t_full,
            "id_agreement": float(same.mean()),
            "id_agreement_or_tie": float((same | tie).mean()),
            "max_rel_depth_err": float(rel.max()) if rel.size else 0.0,
        }
    both = jax.jit(
        jax.vmap(
            lambda d: R.render_cameras(mm, d, camera_ids, height, width, geomgroups, config=config)
        )
    )
    out["both_cameras_fps"] = b / _median_time(both, batch, repeats)  # frames of each camera
    return out


def _test_scene_states(b, seed=0):
    spec = importlib.util.spec_from_file_location("test_render", ROOT / "tests" / "test_render.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    m = mujoco.MjModel.from_xml_string(mod.SCENE_XML)
    rng = np.random.default_rng(seed)
    datas = []
    for _ in range(b):
        d = mujoco.MjData(m)
        d.qpos[:] = mod.QPOS + rng.uniform(-0.3, 0.3, m.nq) * [3, 1, 0.3]
        mujoco.mj_forward(m, d)
        datas.append(d)
    return m, datas, [0, 1], [None, mod.HIDE_HAND], None


def _goal_scene_states(b, seed=0):
    """The goal suite's scene at B reset states, or None when envs.make is not available."""
    try:
        import envs

        make = envs.make
        task = envs.SUITES["goal"][0]
    except (ImportError, AttributeError, KeyError) as e:
        print(f"goal scene skipped: {e!r}")
        return None
    env = make(task)
    m = env.mj_model
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), b))
    datas = []
    for i in range(b):
        d_i = jax.tree.map(lambda x: x[i], states.data)
        datas.append(mjx.get_data(m, d_i))  # poses as MJX computed them (float32 -> float64)
    cams = [m.camera("agentview").id, m.camera("eye_in_hand").id]
    # geom groups of envs/scene.py: 0 scene, 1 arm + fingers, 2 palm (the wrist camera sits in
    # it), 3 collision-only hulls
    return m, datas, cams, [(1, 1, 1, 0, 0, 0), (1, 1, 0, 0, 0, 0)], (env.mjx_model, states.data)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--scenes", default="test,goal")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    results = {}
    for scene in args.scenes.split(","):
        states = (
            _test_scene_states(args.batch) if scene == "test" else _goal_scene_states(args.batch)
        )
        if states is None:
            continue
        m, datas, cams, groups, mjx_states = states
        mm, mb = mjx_states if mjx_states is not None else (None, None)
        res = bench_render(
            m,
            datas,
            camera_ids=cams,
            geomgroups=groups,
            height=args.size,
            width=args.size,
            repeats=args.repeats,
            mjx_model=mm,
            mjx_batch=mb,
        )
        res["ngeom"] = int(m.ngeom)
        results[scene] = res
        print(f"\n== {scene} scene: {m.ngeom} geoms, batch {args.batch}, {args.size}x{args.size}")
        print(
            f"{'camera':>12} {'render f/s':>11} {'dense f/s':>10} {'native f/s':>11} "
            f"{'ratio':>6} {'ids':>8} {'ids|tie':>8} {'max rel':>8} {'compile s':>9}"
        )
        for name, r in res["cameras"].items():
            print(
                f"{name:>12} {r['render_fps']:11.0f} {r['render_dense_fps']:10.0f} "
                f"{r['native_multiray_fps_1thread']:11.0f} {r['render_over_native']:6.2f} "
                f"{r['id_agreement']:8.5f} {r['id_agreement_or_tie']:8.5f} "
                f"{r['max_rel_depth_err']:8.1e} {r['render_compile_s']:9.1f}"
            )
        print(
            f"both cameras in one render_cameras call: {res['both_cameras_fps']:.0f} frames/s "
            "(of each camera)"
        )
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
