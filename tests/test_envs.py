"""Tests of the MJX scenes, tasks, experts and env API (issues 3 and 4, SPEC §4, §9).

Compile time dominates (one `mjx.step` graph costs ~1 min on this CPU), so every physics check
of a scene shares ONE compiled rollout. Goal scene: all ten tasks x 2 initial states in a single
vmapped batch of 20 (the tasks differ only in `TaskParams` arrays), run twice: batch A (plain
experts) and batch B (the same episodes in another order next to rows with NaN / out-of-range
actions and a poisoned state). The clutter scene's physics checks are in tests/test_clutter.py.
Independent references: native MuJoCo (model load, open-loop replay, IK), NumPy (predicates).
"""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import batching, ik, robot, scene, tasks

TASKS = envs.SUITES["goal"]
NEW_SUITES = ("spatial", "object", "long")
GOAL_MJCF_MD5 = "c211713f09ed32f00d0dafb2775fe914"  # frozen (datasets, tests); Newton since s20
T = 110  # control steps per test rollout (expert episodes in the test sample end by step ~95)
N_KEYS = 2


@pytest.fixture(scope="module")
def env():
    return envs.make(TASKS[0], image_size=16, render=False)


@pytest.fixture(scope="module")
def all_params():
    return [envs.make(n, render=False).params for n in TASKS]


@pytest.fixture(scope="module")
def rollout_fn(env):
    """(params[B], keys[B], act[B,T,7], act_mask[B,T], poison[B,T]) -> trajectories [B, T, ...].

    act_mask[t] replaces the expert's action by act[t]; poison[t] puts NaN into qvel before step t
    (a diverged state)."""

    def one(p, key, act, mask, poison):
        s = env.reset_with(p, key)

        def body(s, xs):
            k, a_over, m, bad = xs
            a = jnp.where(m, a_over, env.expert_action_with(p, s, k))
            d = s.data
            s = s.replace(data=d.replace(qvel=jnp.where(bad, jnp.nan, d.qvel)))
            s = env.step_with(p, s, a)
            out = {
                "qpos": s.data.qpos,
                "qvel": s.data.qvel,
                "ctrl": s.data.ctrl,
                "success": s.info["success"],
                "done": s.done,
                "diverged": s.info["diverged"],
                "proprio": s.obs["proprio"],
                "phase": s.info["phase"],
            }
            return s, out

        ks = jax.random.split(key, T)
        _, tr = jax.lax.scan(body, s, (ks, act, mask, poison))
        tr["qpos0"] = s.data.qpos
        return tr

    return jax.jit(jax.vmap(one))


def _keys():
    return jax.random.split(jax.random.PRNGKey(123), N_KEYS)


@pytest.fixture(scope="module")
def batch_a(rollout_fn, all_params):
    rows = [(i, k) for i in range(len(TASKS)) for k in range(N_KEYS)]
    keys = _keys()
    p = batching.stack_trees([all_params[i] for i, _ in rows])
    kk = jnp.stack([keys[k] for _, k in rows])
    b = len(rows)
    act = jnp.zeros((b, T, 7))
    out = rollout_fn(p, kk, act, jnp.zeros((b, T), bool), jnp.zeros((b, T), bool))
    return rows, jax.tree_util.tree_map(np.asarray, out)


PLACE = TASKS.index("put_the_red_block_on_the_plate")
ROWS_B_SAME = 14  # rows 0..13 of batch B = batch A rows 19..6


@pytest.fixture(scope="module")
def batch_b(rollout_fn, all_params):
    rows_a = [(i, k) for i in range(len(TASKS)) for k in range(N_KEYS)]
    rows = list(reversed(rows_a))[:ROWS_B_SAME] + [(PLACE, 0)] * 5 + [rows_a[0]]
    keys = _keys()
    b = len(rows)
    act = np.zeros((b, T, 7), np.float32)
    mask = np.zeros((b, T), bool)
    poison = np.zeros((b, T), bool)
    # rows 14/15: NaN/inf actions at steps 5-7 vs zero actions there (sanitized NaN -> 0).
    act[14, 5:8] = [np.nan, np.inf, -np.inf, np.nan, 0.0, np.nan, np.nan]
    act[14, 5:8, 4] = 0.0
    mask[14, 5:8] = mask[15, 5:8] = True
    act[15, 5:8] = [0.0] * 7
    # rows 16/17: out-of-range actions vs their clipped values.
    act[16, 10:14] = [7.0, -3.0, 1e9, 0.5, -2.0, 0.0, 5.0]
    act[17, 10:14] = [1.0, -1.0, 1.0, 0.5, -1.0, 0.0, 1.0]
    mask[16, 10:14] = mask[17, 10:14] = True
    # row 18: poisoned (NaN) state at step 30.
    poison[18, 30] = True
    p = batching.stack_trees([all_params[i] for i, _ in rows])
    kk = jnp.stack([keys[k] for _, k in rows])
    out = rollout_fn(p, kk, jnp.asarray(act), jnp.asarray(mask), jnp.asarray(poison))
    return rows, jax.tree_util.tree_map(np.asarray, out)


# ---------------------------------------------------------------------------------------------
def test_suites_and_make_errors():
    assert len(TASKS) == 10 and len(set(TASKS)) == 10
    assert list(envs.SUITES) == ["spatial", "object", "goal", "long"]
    names = [t for ts in envs.SUITES.values() for t in ts]
    assert len(names) == 40 and len(set(names)) == 40
    assert all(len(envs.SUITES[s]) == 10 for s in envs.SUITES)
    assert envs.SUITE_SCENES == {
        "spatial": "clutter",
        "object": "clutter",
        "goal": "goal",
        "long": "clutter",
    }
    instr = [tasks.TASKS[n].instruction for n in names]
    assert len(set(instr)) == 40 and all(i and i == i.strip() for i in instr)
    assert all(
        tasks.TASKS[n].scene == envs.SUITE_SCENES[s] for s in envs.SUITES for n in envs.SUITES[s]
    )
    with pytest.raises(ValueError, match="unknown scene"):
        scene.build_mjcf("nope")
    with pytest.raises(ValueError, match="valid tasks: .*open_the_drawer"):
        envs.make("no_such_task")
    e = envs.make("press_the_button", render=False)
    assert e.instruction == "press the button" and e.max_steps > 0
    assert isinstance(e.mj_model, mujoco.MjModel)
    with pytest.raises(ValueError, match="image_size"):
        envs.make("press_the_button", image_size=0)


_COLLIDING = {
    "goal": {
        "table",
        "plate",
        "basket_wall0",
        "basket_wall1",
        "basket_wall2",
        "basket_wall3",
        "red_block",
        "green_block",
        "bowl",
        "pad_r",
        "pad_l",
        "handle",
        "button",
    },
    "clutter": {
        "table",
        "plate",
        "basket_wall0",
        "basket_wall1",
        "basket_wall2",
        "basket_wall3",
        "drawer_bottom",
        *scene.CLUTTER_OBJECTS,
        "pad_r",
        "pad_l",
        "handle",
        "button",
    },
}


@pytest.mark.parametrize("name", scene.SCENES)
def test_mjcf_native_load_and_pruning(name):
    xml = scene.build_mjcf(name)
    if name == "goal":
        import hashlib

        assert xml == scene.build_mjcf() and hashlib.md5(xml.encode()).hexdigest() == GOAL_MJCF_MD5
    m = mujoco.MjModel.from_xml_string(xml)
    assert m.nmat >= 1
    assert not np.any(m.geom_type == mujoco.mjtGeom.mjGEOM_CYLINDER)
    assert m.opt.timestep == pytest.approx(0.005)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER  # see scene.py: damping in joints
    arm_dof = [m.jnt_dofadr[scene.name2id(m, "joint", j)] for j in scene.ARM_JOINTS]
    assert np.all(m.dof_damping[arm_dof] == 40) and np.all(m.actuator_biasprm[:, 2] == 0)
    assert m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    assert (
        m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON  # stepped by envs.solver.step (no LAPACK)
        and m.opt.jacobian == mujoco.mjtJacobian.mjJAC_SPARSE
    )
    # same solver settings in every scene (new tasks are data, not new mechanisms)
    g = scene.load_model("goal")
    assert (m.opt.iterations, m.opt.ls_iterations, m.nu) == (
        g.opt.iterations,
        g.opt.ls_iterations,
        g.nu,
    )
    for n in ("agentview", "eye_in_hand"):
        assert scene.name2id(m, "camera", n) >= 0
    colliding = {
        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g)
        for g in range(m.ngeom)
        if m.geom_contype[g] or m.geom_conaffinity[g]
    }
    assert colliding == _COLLIDING[name]
    body = m.geom_bodyid
    arm = [
        scene.name2id(m, "body", b)
        for b in (
            "shoulder",
            "upper_arm",
            "forearm",
            "wrist1",
            "wrist2",
            "hand",
            "finger_r",
            "finger_l",
        )
    ]
    assert np.all(m.body_gravcomp[arm] == 1)
    assert {int(m.geom_group[g]) for g in range(m.ngeom) if body[g] in arm} <= {1, 2}
    # the robot is the same in every scene: the goal scene's home pose puts the tool at HOME
    d = mujoco.MjData(m)
    ids = robot.RobotIds.from_model(m)
    d.qpos[ids.arm_qpos] = robot.home_qpos()
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[ids.tool_site], robot.HOME_TOOL_POS, atol=1e-4)


def test_reset_determinism_and_ranges(env, batch_a, batch_b):
    """Resets inside the shared rollouts: the same key gives the same state in either batch,
    different keys different states, all within the documented ranges, at the home pose."""
    rows_a, a = batch_a
    rows_b, b = batch_b
    for rb, row in enumerate(rows_b):
        np.testing.assert_array_equal(b["qpos0"][rb], a["qpos0"][rows_a.index(row)])
    assert not np.allclose(a["qpos0"][0], a["qpos0"][1])  # same task, other key
    m = env.mj_model
    for r, (i, _) in enumerate(rows_a):
        q = a["qpos0"][r]
        ranges = envs.tasks.TASKS[TASKS[i]].init_ranges()
        for name in ("red_block", "green_block", "bowl"):
            adr = m.jnt_qposadr[scene.name2id(m, "joint", f"{name}_jnt")]
            (xl, xh), (yl, yh) = ranges[name]
            assert xl <= q[adr] <= xh and yl <= q[adr + 1] <= yh, (TASKS[i], name)
        lo, hi = ranges["drawer"]
        assert lo <= q[m.jnt_qposadr[scene.name2id(m, "joint", "drawer")]] <= hi
        np.testing.assert_allclose(q[env.ids.arm_qpos], robot.home_qpos(), atol=1e-6)
    assert (
        TASKS[1] == "close_the_drawer"
        and envs.tasks.TASKS[TASKS[1]].init_ranges()["drawer"][0] >= 0.12
    )


def _constructed_states(env, qpos0):
    """Per task: (positive qpos, negative qpos) built by hand from the scene geometry."""
    m = env.mj_model
    adr = lambda n: m.jnt_qposadr[scene.name2id(m, "joint", n)]

    def put(q, obj, xyz):
        q = q.copy()
        a = adr(f"{obj}_jnt")
        q[a : a + 3] = xyz
        q[a + 3 : a + 7] = [1, 0, 0, 0]
        return q

    def joint(q, n, v):
        q = q.copy()
        q[adr(n)] = v
        return q

    px, py = scene.PLATE_POS
    ptop = 2 * scene.PLATE_HALF[2]
    bx, by = scene.BASKET_POS
    zx, zy = scene.ZONE_POS
    b, bz = scene.BLOCK_HALF, scene.BOWL_HALF[2]
    gx, gy = 0.13, -0.08
    q0 = put(qpos0, "green_block", (gx, gy, b))
    out = {
        "open_the_drawer": (joint(q0, "drawer", 0.14), joint(q0, "drawer", 0.05)),
        "close_the_drawer": (joint(q0, "drawer", 0.002), joint(q0, "drawer", 0.05)),
        "press_the_button": (joint(q0, "button", -0.013), joint(q0, "button", -0.004)),
        "put_the_red_block_on_the_plate": (
            put(q0, "red_block", (px + 0.02, py - 0.02, ptop + b)),
            put(q0, "red_block", (px, py, ptop + b + 0.06)),
        ),
        "put_the_bowl_on_the_plate": (
            put(q0, "bowl", (px - 0.01, py + 0.02, ptop + bz)),
            put(q0, "bowl", (px + 0.12, py, bz)),
        ),
        "put_the_green_block_in_the_basket": (
            put(q0, "green_block", (bx + 0.03, by - 0.02, b)),
            put(q0, "green_block", (bx, by, b + 0.10)),
        ),
        "put_the_red_block_in_the_basket": (
            put(q0, "red_block", (bx - 0.02, by + 0.03, b)),
            put(q0, "red_block", (bx + 0.09, by, b)),
        ),
        "put_the_bowl_in_the_basket": (
            put(q0, "bowl", (bx, by, bz)),
            put(q0, "bowl", (bx, by + 0.1, bz)),
        ),
        "stack_the_red_block_on_the_green_block": (
            put(q0, "red_block", (gx + 0.005, gy, 3 * b)),
            put(q0, "red_block", (gx + 0.03, gy, 3 * b)),
        ),
        "push_the_green_block_to_the_yellow_zone": (
            put(q0, "green_block", (zx + 0.02, zy - 0.02, b)),
            put(q0, "green_block", (zx - 0.07, zy, b)),
        ),
    }
    assert set(out) == set(TASKS)
    return out


def test_predicates_on_constructed_states(env, all_params):
    qpos0 = np.asarray(jax.jit(env.init_qpos)(all_params[0], jax.random.PRNGKey(0)))
    states = _constructed_states(env, qpos0)
    qs, ps, want = [], [], []
    for i, n in enumerate(TASKS):
        pos, neg = states[n]
        qs += [pos, neg]
        ps += [all_params[i]] * 2
        want += [True, False]
    # plus every task's own initial state (none of them starts solved)
    init = jax.jit(jax.vmap(env.init_qpos))(
        batching.stack_trees(all_params), jax.random.split(jax.random.PRNGKey(1), len(TASKS))
    )
    qs += list(np.asarray(init))
    ps += all_params
    want += [False] * len(TASKS)
    f = jax.jit(
        jax.vmap(
            lambda p, q: (
                tasks.success(p, env.data_from_qpos(q)),
                robot.proprio(env.data_from_qpos(q), env.ids),
            )
        )
    )
    got, pr = f(batching.stack_trees(ps), jnp.asarray(np.stack(qs), jnp.float32))
    assert np.asarray(got).tolist() == want
    # proprio at the home pose: tool position, axis-angle of R_down (|.| = pi), open fingers
    pr = np.asarray(pr)
    assert pr.shape == (len(qs), 8) and pr.dtype == np.float32
    np.testing.assert_allclose(
        pr[:, :3], np.broadcast_to(robot.HOME_TOOL_POS, (len(qs), 3)), atol=1e-4
    )
    np.testing.assert_allclose(np.linalg.norm(pr[:, 3:6], axis=1), np.pi, atol=1e-4)
    np.testing.assert_allclose(pr[:, 6:], scene.FINGER_OPEN, atol=1e-6)


def test_expert_solves_every_task(batch_a):
    rows, out = batch_a
    succ = out["success"][:, -1]
    failed = [(TASKS[i], k) for (i, k), s in zip(rows, succ) if not s]
    assert not failed, f"expert failed on {failed}"
    assert not out["diverged"].any()
    # success is latched: once true it stays true; done from that step on
    first = out["success"].argmax(axis=1)
    for r in range(len(rows)):
        assert out["success"][r, first[r] :].all() and out["done"][r, first[r] :].all()
        assert not out["done"][r, : first[r]].any()


def test_vmapped_batch_is_independent_of_its_neighbours(batch_a, batch_b):
    """The same (task, key) gives the same trajectory in another batch position next to other
    tasks, NaN-action rows and a diverged row (each env only sees its own slice)."""
    rows_a, a = batch_a
    rows_b, b = batch_b
    for rb in list(range(ROWS_B_SAME)) + [19]:
        ra = rows_a.index(rows_b[rb])
        np.testing.assert_allclose(b["qpos"][rb], a["qpos"][ra], atol=1e-5, rtol=0)
        assert (b["success"][rb] == a["success"][ra]).all()


def test_nan_and_out_of_range_actions_are_sanitized(batch_b):
    _, b = batch_b
    for r in range(20):
        assert np.isfinite(b["qpos"][r]).all() and np.isfinite(b["ctrl"][r]).all()
    np.testing.assert_array_equal(b["qpos"][14], b["qpos"][15])
    np.testing.assert_array_equal(b["qpos"][16], b["qpos"][17])
    np.testing.assert_array_equal(
        robot.sanitize_action(jnp.array([np.nan, np.inf, -np.inf, 2, -2, 0.3, -0.1])),
        np.array([0, 0, 0, 1, -1, 0.3, -0.1], np.float32),
    )
    with pytest.raises(ValueError, match="shape"):
        robot.sanitize_action(jnp.zeros(6))


def test_nan_state_ends_only_that_episode_as_failed(batch_a, batch_b):
    rows_a, a = batch_a
    _, b = batch_b
    assert b["diverged"][18, 30:].all() and not b["diverged"][18, :30].any()
    assert b["done"][18, 30:].all() and not b["success"][18].any()
    assert np.isfinite(b["qpos"][18]).all() and np.isfinite(b["qvel"][18]).all()
    assert np.isfinite(b["proprio"][18]).all()
    assert not b["diverged"][np.arange(20) != 18].any()
    # before the poison the row matched the healthy episode of the same task and key
    ra = rows_a.index((PLACE, 0))
    np.testing.assert_allclose(b["qpos"][18, :30], a["qpos"][ra, :30], atol=1e-5)


def test_native_mujoco_replay_agrees(env, batch_a):
    """Open-loop replay of the MJX servo targets in native MuJoCo (float64, full contact set)
    carries the red block to the same place (SPEC §9 reports ~3 mm)."""
    rows, a = batch_a
    r = rows.index((PLACE, 0))
    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = a["qpos0"][r]
    mujoco.mj_forward(m, d)
    blk = m.jnt_qposadr[scene.name2id(m, "joint", "red_block_jnt")]
    tool = scene.name2id(m, "site", "tool")
    native_blk, native_tool = [], []
    for t in range(T):
        d.ctrl[:] = a["ctrl"][r, t]
        for _ in range(scene.N_SUBSTEPS):
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        native_blk.append(d.qpos[blk : blk + 3].copy())
        native_tool.append(d.site_xpos[tool].copy())
    native_blk, native_tool = np.array(native_blk), np.array(native_tool)
    mjx_blk = a["qpos"][r][:, blk : blk + 3]
    lifted = mjx_blk[:, 2] > 0.08
    assert lifted.any() and (native_blk[lifted, 2] > 0.06).all()  # the grasp holds natively too
    assert np.abs(native_blk - mjx_blk).max() < 0.01
    assert np.abs(native_tool - a["proprio"][r][:, :3]).max() < 0.01
    px, py = scene.PLATE_POS
    assert np.abs(native_blk[-1, :2] - (px, py)).max() < scene.PLATE_HALF[0] - 0.01


def test_rotation_log_map_matches_mujoco():
    rng = np.random.default_rng(0)
    vs = rng.normal(size=(64, 3))
    vs /= np.linalg.norm(vs, axis=1, keepdims=True)
    angles = np.concatenate([rng.uniform(0, np.pi, 60), [np.pi - 1e-4, 1e-6, 0.0, np.pi / 2]])
    mats, want = [], []
    for v, ang in zip(vs, angles):
        q = np.zeros(4)
        mujoco.mju_axisAngle2Quat(q, v, ang)
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, q)
        mats.append(r.reshape(3, 3))
        rv = np.zeros(3)
        mujoco.mju_quat2Vel(rv, q, 1.0)
        want.append(rv)
    got = np.asarray(jax.jit(jax.vmap(ik.log_map))(jnp.asarray(np.array(mats), jnp.float32)))
    np.testing.assert_allclose(got, np.array(want), atol=2e-3)  # float32 near pi
    back = np.asarray(jax.vmap(ik.exp_map)(jnp.asarray(got)))
    np.testing.assert_allclose(back, np.array(mats), atol=1e-4)
    # the 180-degree error does not vanish (the vee-of-skew error would, SPEC §9)
    assert np.linalg.norm(
        np.asarray(ik.log_map(jnp.diag(jnp.array([1.0, -1.0, -1.0]))))
    ) == pytest.approx(np.pi, abs=1e-5)


def test_unrolled_cholesky_matches_numpy():
    """envs.ik's LAPACK-free Cholesky (the IK's solve; the scenes' Newton via envs.solver)
    equals numpy.linalg.cholesky / solve on SPD matrices: the IK's 6 x 6 and a 16 x 16 (the scene's
    nv = 28 Hessian would cost the suite more compile time for the same loop)."""

    @jax.jit
    def factor_and_solve(a, b):
        l = ik.cholesky(a)
        return l, ik.cholesky_solve(l, b)

    rng = np.random.default_rng(3)
    for n in (6, 16):
        a = rng.normal(size=(n, n))
        a = a @ a.T + n * np.eye(n)
        b = rng.normal(size=n)
        l, x = factor_and_solve(jnp.asarray(a, jnp.float32), jnp.asarray(b, jnp.float32))
        np.testing.assert_allclose(np.asarray(l), np.linalg.cholesky(a), rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b), rtol=1e-4, atol=1e-6)
    assert ik.spd_solve(jnp.eye(2) * 4.0, jnp.array([2.0, 8.0])).tolist() == [0.5, 2.0]


def test_newton_without_lapack_swaps_only_mjx_solvers_cholesky():
    """envs.solver: inside the context MJX's solver module sees envs.ik's Cholesky under
    jax.scipy.linalg (solving like NumPy) and jax itself for every other name; outside it, jax."""
    from mujoco.mjx._src import solver as mjx_solver

    from envs.solver import newton_without_lapack

    a = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]])
    b = np.array([1.0, -2.0, 0.5])
    with newton_without_lapack():
        linalg = mjx_solver.jax.scipy.linalg
        x = linalg.cho_solve(linalg.cho_factor(jnp.asarray(a, jnp.float32)), jnp.asarray(b))
        np.testing.assert_allclose(np.asarray(x), np.linalg.solve(a, b), rtol=1e-5)
        assert mjx_solver.jax.lax is jax.lax and mjx_solver.jax.numpy is jax.numpy
        assert jax.scipy.linalg.cho_factor is not linalg.cho_factor  # jax itself is untouched
    assert mjx_solver.jax is jax


def test_scene_step_traces_no_lapack_cholesky(env):
    """The scene's Newton step, vmapped as the env batches it, holds no `cholesky` primitive
    (JAX's batched LAPACK kernel, docs/ENVS.md "No LAPACK") while plain `mjx.step` of the same
    model does; neither is compiled."""
    import jax.extend as jex
    from mujoco import mjx

    from envs import solver

    d = jax.tree.map(lambda x: jnp.stack([x, x]), env._data0)

    def names(jaxpr):  # primitive names, nested jaxprs (loops, conds, pjit) included
        for e in jaxpr.eqns:
            yield e.primitive.name
            for v in e.params.values():
                for sub in v if isinstance(v, (list, tuple)) else [v]:
                    if isinstance(sub, jex.core.ClosedJaxpr):
                        yield from names(sub.jaxpr)
                    elif isinstance(sub, jex.core.Jaxpr):
                        yield from names(sub)

    def primitives(step):
        return set(names(jax.make_jaxpr(jax.vmap(lambda x: step(env.mjx_model, x)))(d).jaxpr))

    assert "cholesky" in primitives(mjx.step)
    assert "cholesky" not in primitives(solver.step)


def test_proprio_orientation_is_continuous_through_the_half_turn():
    """Tool-down orientations tilted either way: log_map's vector flips sign, the proprio's
    canonical vector does not, and both are the same rotation (MuJoCo's quaternion maths)."""
    down = np.zeros(4)
    mujoco.mju_axisAngle2Quat(down, np.array([1.0, 0.0, 0.0]), np.pi)
    got, raw = [], []
    for tilt in np.linspace(-0.05, 0.05, 11):  # small rotations about x, y, z on top of "down"
        for axis in ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]):
            dq, q = np.zeros(4), np.zeros(4)
            mujoco.mju_axisAngle2Quat(dq, np.array(axis), tilt)
            mujoco.mju_mulQuat(q, down, dq)
            mat = np.zeros(9)
            mujoco.mju_quat2Mat(mat, q)
            w = ik.log_map(jnp.asarray(mat.reshape(3, 3), jnp.float32))
            c = np.asarray(robot.canonical_rotvec(w))
            raw.append(np.asarray(w))
            got.append(c)
            back = np.zeros(4)
            mujoco.mju_axisAngle2Quat(back, c / np.linalg.norm(c), np.linalg.norm(c))
            assert abs(abs(np.dot(back, q)) - 1.0) < 1e-5  # same rotation (q and -q are equal)
    got, raw = np.array(got), np.array(raw)
    assert (raw[:, 0] > 3.0).any() and (raw[:, 0] < -3.0).any()  # the raw vector does flip
    assert (got[:, 0] > 3.0).all() and np.abs(got[:, 1:]).max() < 0.1  # the canonical one does not
    assert np.abs(np.diff(got[::3, 0])).max() < 0.06  # and varies smoothly with the x tilt
    small = jnp.asarray([0.0, 0.3, -0.2])  # small rotations are left alone
    np.testing.assert_array_equal(np.asarray(robot.canonical_rotvec(small)), np.asarray(small))


def test_ik_converges_like_native(env):
    m = env.mj_model
    ids = env.ids
    p_t = np.array([0.12, 0.02, 0.12])
    r_t = np.asarray(ik.exp_map(jnp.array([0.0, 0.0, 0.6]))) @ robot.R_DOWN
    d0 = env.data_from_qpos(env._qpos0)
    solve = jax.jit(
        lambda d: ik.solve_ik(
            env.mjx_model,
            d,
            jnp.asarray(p_t, jnp.float32),
            jnp.asarray(r_t, jnp.float32),
            site_id=ids.tool_site,
            body_id=ids.tool_body,
            qpos_ids=jnp.asarray(ids.arm_qpos),
            dof_ids=jnp.asarray(ids.arm_dof),
            iters=40,
        )
    )
    q_arm, _ = solve(d0)
    # check the JAX solution with native forward kinematics
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(env._qpos0)
    d.qpos[ids.arm_qpos] = np.asarray(q_arm)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[ids.tool_site], p_t, atol=2e-4)
    rot_err = np.asarray(
        ik.log_map(jnp.asarray(r_t @ d.site_xmat[ids.tool_site].reshape(3, 3).T, jnp.float32))
    )
    assert np.linalg.norm(rot_err) < 2e-3
    # the NumPy/native DLS from the same start converges to the same joints
    dn = mujoco.MjData(m)
    dn.qpos[:] = np.asarray(env._qpos0)
    err = robot.native_ik(m, dn, ids, p_t, r_t, iters=40)
    assert np.linalg.norm(err) < 1e-4
    np.testing.assert_allclose(dn.qpos[ids.arm_qpos], np.asarray(q_arm), atol=2e-3)


def test_chunked_vmap_matches_vmap():
    f = lambda x, y: jnp.sin(x) * y.sum()
    x, y = jnp.arange(8.0), jnp.ones((8, 3))
    np.testing.assert_allclose(batching.chunked_vmap(f, 2)(x, y), jax.vmap(f)(x, y), rtol=1e-6)
    with pytest.raises(ValueError, match="multiple"):
        batching.chunked_vmap(f, 3)(x, y)
    with pytest.raises(ValueError, match="chunk"):
        batching.chunked_vmap(f, 256)


# One task of every suite; the three clutter tasks share one compiled reset + render.
RENDER_TASKS = {"goal": [TASKS[3]], "clutter": [envs.SUITES[s][0] for s in NEW_SUITES]}


@pytest.mark.parametrize("scene_name", scene.SCENES)
def test_rendered_observation(scene_name):
    names = RENDER_TASKS[scene_name]
    e = envs.make(names[0], image_size=16)

    def f(p, key):
        s = e.reset_with(p, key)
        return s.obs, e.render(s.data, "eye_in_hand"), e.render(s.data, "agentview")

    fj = jax.jit(f)
    m = e.mj_model
    gid = lambda n: scene.name2id(m, "geom", n)
    hulls = [n for n in ("bowl", "black_bowl_a", "black_bowl_b") if n in _COLLIDING[scene_name]]
    for n in names:
        spec = tasks.TASKS[n]
        obs, (_, _, gid_w), (_, depth_a, gid_a) = fj(
            envs.make(n, render=False).params, jax.random.PRNGKey(0)
        )
        for cam in ("agentview", "eye_in_hand"):
            img = np.asarray(obs[f"{cam}_rgb"])
            assert img.shape == (16, 16, 3) and img.dtype == np.uint8
            assert img.std() > 5  # not a blank picture
        # the wrist camera sits in the palm (group 2), which its geomgroup mask hides
        assert not np.any(np.asarray(gid_w) == gid("palm"))
        assert np.mean(np.asarray(gid_w) == gid("table")) > 0.3
        # third person: the table fills a good part of the view; the bowls' hulls (group 3) are hidden
        gid_a = np.asarray(gid_a)
        assert np.mean(gid_a == gid("table")) > 0.2
        assert not np.isin(gid_a, [gid(h) for h in hulls]).any()
        if scene_name == "clutter":
            # objects the task leaves in the parking row are outside the third-person view
            ranges = spec.init_ranges()
            parked = [o for o in scene.CLUTTER_OBJECTS if ranges[o] == tasks.CLUTTER_INIT[o]]
            assert parked or spec in tasks.OBJECT_TASKS
            assert not np.isin(gid_a, [gid(o) for o in parked]).any()
