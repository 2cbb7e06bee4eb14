"""The clutter scene of the spatial, object and long suites (issue 4; SPEC §4, §9): its experts,
resets, task predicates and native-MuJoCo replay. Split from tests/test_envs.py so that the two
scenes' compiles run on different pytest-xdist workers.

Compile time dominates (one `mjx.step` graph costs ~1 min on this CPU), so every physics check
shares ONE compiled rollout: 3 of the 30 tasks (all 30 with LEEVLA_SLOW_TESTS=1) x 1 initial
state in one vmapped batch, a compiled 50-step segment called until every expert is done; resets
and predicates cover all 30. Independent references: native MuJoCo (open-loop replay), NumPy
(predicates).
"""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs import batching, robot, scene, tasks

NEW_SUITES = ("spatial", "object", "long")
CLUTTER_TASKS = [t for s in NEW_SUITES for t in envs.SUITES[s]]
SEG = 50  # steps per compiled segment
MAX_SEGS = 5  # 250 steps cap (the longest of the bench's 3,000 expert episodes is 219 steps)
SPATIAL, OBJECT, LONG = (tasks.SPATIAL_TASKS, tasks.OBJECT_TASKS, tasks.LONG_TASKS)
NATIVE_CHECK = [envs.SUITES[s][0] for s in NEW_SUITES]  # one task per new suite
# The expert rollout runs the first task of each new suite (those of the native replay): the
# batch's physics costs as much as its compile here (MJX time grows with the batch on CPU), and
# 3 of 30 keep the suite under its 8 minutes. LEEVLA_SLOW_TESTS=1 rolls out all 30;
# bench/experts.py measures every task on 100 initial states (docs/ENVS.md).
ROLLOUT_TASKS = CLUTTER_TASKS if os.environ.get("LEEVLA_SLOW_TESTS") else NATIVE_CHECK
ROLLOUT_ROWS = [CLUTTER_TASKS.index(n) for n in ROLLOUT_TASKS]  # their rows in CLUTTER_TASKS


@pytest.fixture(scope="module")
def cenv():
    return envs.make(CLUTTER_TASKS[0], render=False)


@pytest.fixture(scope="module")
def clutter_params():
    return [envs.make(n, render=False).params for n in CLUTTER_TASKS]


@pytest.fixture(scope="module")
def clutter_q0(cenv, clutter_params):
    """Initial qpos [30, nq] of every clutter task at key 0 (the sampler alone, no physics)."""
    f = jax.jit(jax.vmap(cenv.init_qpos))
    return np.asarray(
        f(
            batching.stack_trees(clutter_params),
            jnp.stack([jax.random.PRNGKey(0)] * len(CLUTTER_TASKS)),
        )
    )


@pytest.fixture(scope="module")
def clutter_run(cenv, clutter_params):
    """ROLLOUT_TASKS x initial state key 0 in one vmapped batch; one compiled SEG-step segment
    called until every expert succeeded (at most MAX_SEGS times). Trajectories [B, T, ...], rows
    in ROLLOUT_TASKS order."""
    e = cenv

    def seg(p, s, key):
        def body(s, k):
            s = e.step_with(p, s, e.expert_action_with(p, s, k))
            return s, {
                "qpos": s.data.qpos,
                "ctrl": s.data.ctrl,
                "success": s.info["success"],
                "done": s.done,
                "diverged": s.info["diverged"],
                "tool": s.obs["proprio"][:3],
            }

        return jax.lax.scan(body, s, jax.random.split(key, SEG))

    p = batching.stack_trees([clutter_params[r] for r in ROLLOUT_ROWS])
    keys = jnp.stack([jax.random.PRNGKey(0)] * len(ROLLOUT_TASKS))
    state = jax.jit(jax.vmap(e.reset_with))(p, keys)
    qpos0 = np.asarray(state.data.qpos)
    segj = jax.jit(jax.vmap(seg))
    parts = []
    for i in range(MAX_SEGS):
        state, tr = segj(p, state, jax.vmap(lambda k: jax.random.fold_in(k, i))(keys))
        parts.append(jax.tree_util.tree_map(np.asarray, tr))
        if np.asarray(state.info["success"]).all():
            break
    out = {k: np.concatenate([x[k] for x in parts], axis=1) for k in parts[0]}
    out["qpos0"] = qpos0
    return out


def test_clutter_experts_solve_every_task(clutter_run):
    """Small sample (1 initial state of each of ROLLOUT_TASKS, one batch); the full 100-state
    figures are bench/experts.py's (docs/ENVS.md)."""
    out = clutter_run
    succ = out["success"][:, -1]
    failed = [n for n, ok in zip(ROLLOUT_TASKS, succ) if not ok]
    assert not failed, f"expert failed on {failed}"
    assert not out["diverged"].any()
    first = out["success"].argmax(axis=1)
    for r, n in enumerate(ROLLOUT_TASKS):
        assert out["success"][r, first[r] :].all() and out["done"][r, first[r] :].all()
        assert not out["done"][r, : first[r]].any()
        assert first[r] + 1 <= tasks.TASKS[n].max_steps, n  # within the task's horizon
    # two-step tasks take longer than one pick-and-place
    is_long = np.array([tasks.TASKS[n] in LONG for n in ROLLOUT_TASKS])
    assert np.median(first[is_long]) > np.median(first[~is_long])


def _obj_adr(m, o):
    return m.jnt_qposadr[scene.name2id(m, "joint", f"{o}_jnt")]


def test_clutter_reset_ranges(cenv, clutter_run, clutter_q0, clutter_params):
    """Initial states: inside each task's ranges (x, y, rest height + dz), parked objects exactly
    at their parking spots, at the home pose; the same key in a fresh call gives the same state."""
    m = cenv.mj_model
    q0 = clutter_q0
    for r, n in enumerate(CLUTTER_TASKS):
        ranges = tasks.TASKS[n].init_ranges()
        for o, od in scene.CLUTTER_OBJECTS.items():
            a = _obj_adr(m, o)
            (xl, xh), (yl, yh), (zl, zh) = ranges[o]
            z = q0[r, a + 2] - od.half[2] - 0.0005
            assert xl - 1e-6 <= q0[r, a] <= xh + 1e-6 and yl - 1e-6 <= q0[r, a + 1] <= yh + 1e-6, (
                n,
                o,
            )
            assert zl - 1e-6 <= z <= zh + 1e-6, (n, o)
            np.testing.assert_array_equal(q0[r, a + 3 : a + 7], [1, 0, 0, 0])
        lo, hi = ranges["drawer"]
        assert lo <= q0[r, cenv._qadr("drawer")] <= hi
        np.testing.assert_allclose(q0[r, cenv.ids.arm_qpos], robot.home_qpos(), atol=1e-6)
    np.testing.assert_array_equal(clutter_run["qpos0"], q0[ROLLOUT_ROWS])  # reset_with == sampler
    sp = CLUTTER_TASKS.index("pick_up_the_black_bowl_on_the_plate_and_place_it_in_the_basket")
    assert q0[sp, _obj_adr(m, "black_bowl_a") + 2] > 0.03  # starts on the plate
    again = np.asarray(jax.jit(cenv.init_qpos)(clutter_params[5], jax.random.PRNGKey(0)))
    np.testing.assert_array_equal(again, q0[5])
    other = np.asarray(jax.jit(cenv.init_qpos)(clutter_params[5], jax.random.PRNGKey(1)))
    assert not np.allclose(other, q0[5])
    # the object suite's target visits a different grid slot in every task
    slots = {t.init_ranges()[o][:2] for t, o in zip(OBJECT, tasks.OBJECT_DESCRIPTIONS)}
    assert len(slots) == 10


def _np_success(spec, m, d) -> bool:
    """NumPy/native reference of the task predicate (tasks.Condition semantics) on native data."""
    ok = True
    for c in spec.success:
        if c.kind in ("in_box", "not_in_box"):
            pa = d.site_xpos[scene.name2id(m, "site", c.a)]
            pb = d.site_xpos[scene.name2id(m, "site", c.b)]
            inside = (
                abs(pa[0] - pb[0]) <= c.half[0]
                and abs(pa[1] - pb[1]) <= c.half[1]
                and c.z_lo <= pa[2] - pb[2] <= c.z_hi
            )
            ok &= inside if c.kind == "in_box" else not inside
        else:
            q = d.qpos[m.jnt_qposadr[scene.name2id(m, "joint", c.a)]]
            ok &= (q < c.value) if c.kind == "joint_lt" else (q > c.value)
    return bool(ok)


def _clutter_states(cenv, q_init):
    """Hand-built (qpos, task index, expected) triples: per task one state with every step done
    (True) and one per missing/wrong step (False); the spatial tasks also with the identical
    distractor bowl placed on the target instead of the right one (False) and both there (False)."""
    m = cenv.mj_model
    d = mujoco.MjData(m)
    px, py = scene.PLATE_POS
    ptop = 2 * scene.PLATE_HALF[2]
    bx, by = scene.BASKET_POS
    hz = lambda o: scene.CLUTTER_OBJECTS[o].half[2]

    def put(q, o, xyz):
        q = q.copy()
        a = _obj_adr(m, o)
        q[a : a + 3], q[a + 3 : a + 7] = xyz, [1, 0, 0, 0]
        return q

    def joint(q, n, v):
        q = q.copy()
        q[cenv._qadr(n)] = v
        return q

    def drawer_floor(q):  # world position of the open drawer's exposed floor centre (native FK)
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        return d.site_xpos[scene.name2id(m, "site", "drawer_inside")].copy()

    on_plate = lambda q, o, dx=0.0: put(q, o, (px + dx, py + 0.01, ptop + hz(o)))
    in_basket = lambda q, o, dy=0.0: put(q, o, (bx + 0.01, by + dy, hz(o)))
    out = []
    for r, n in enumerate(CLUTTER_TASKS):
        q0 = q_init[r]
        spec = tasks.TASKS[n]
        if spec in SPATIAL:
            tgt = on_plate if n.endswith("place_it_on_the_plate") else in_basket
            good = tgt(q0, "black_bowl_a")
            out += [
                (good, r, True),
                (tgt(q0, "black_bowl_b"), r, False),
                (tgt(tgt(q0, "black_bowl_a", -0.03), "black_bowl_b", 0.03), r, False),
            ]
        elif spec in OBJECT:
            obj = list(tasks.OBJECT_DESCRIPTIONS)[OBJECT.index(spec)]
            other = list(tasks.OBJECT_DESCRIPTIONS)[(OBJECT.index(spec) + 1) % 10]
            out += [
                (in_basket(q0, obj), r, True),
                (in_basket(q0, other), r, False),
                (put(q0, obj, (bx, by, hz(obj) + 0.08)), r, False),
            ]  # held above, not in
        out.append((q0, r, False))  # no task starts solved
    L = {t.name: i for i, t in enumerate(LONG)}
    base = len(SPATIAL) + len(OBJECT)
    qd = lambda name: q_init[base + L[name]]
    opened = lambda q: joint(q, "drawer", 0.14)
    pressed = lambda q: joint(q, "button", -0.013)

    def in_drawer(q, o):
        f = drawer_floor(q)
        return put(q, o, (f[0], f[1], f[2] + hz(o)))

    stack = lambda q: put(
        q,
        "red_block",
        (
            *q[_obj_adr(m, "green_block") : _obj_adr(m, "green_block") + 2],
            q[_obj_adr(m, "green_block") + 2] + 2 * scene.BLOCK_HALF,
        ),
    )
    cases = {  # name -> (all steps done, [each with one step missing])
        "open_the_drawer_and_put_the_red_block_inside": lambda q: (
            in_drawer(opened(q), "red_block"),
            [opened(q), joint(in_drawer(opened(q), "red_block"), "drawer", 0.05)],
        ),
        "put_the_bowl_on_the_plate_and_press_the_button": lambda q: (
            pressed(on_plate(q, "bowl")),
            [on_plate(q, "bowl"), pressed(q)],
        ),
        "put_both_the_red_block_and_the_green_block_in_the_basket": lambda q: (
            in_basket(in_basket(q, "red_block", -0.03), "green_block", 0.03),
            [in_basket(q, "red_block"), in_basket(q, "green_block")],
        ),
        "put_the_red_block_on_the_plate_and_the_green_block_in_the_basket": lambda q: (
            in_basket(on_plate(q, "red_block"), "green_block"),
            [on_plate(q, "red_block"), in_basket(on_plate(q, "green_block"), "red_block")],
        ),
        "open_the_drawer_and_press_the_button": lambda q: (
            pressed(opened(q)),
            [opened(q), pressed(q)],
        ),
        "put_the_red_block_in_the_basket_and_press_the_button": lambda q: (
            pressed(in_basket(q, "red_block")),
            [in_basket(q, "red_block"), pressed(q)],
        ),
        "put_the_green_block_in_the_drawer_and_close_it": lambda q: (
            in_drawer(joint(q, "drawer", 0.0), "green_block"),
            [in_drawer(q, "green_block"), joint(q, "drawer", 0.0)],
        ),
        "put_the_bowl_on_the_plate_and_the_red_block_in_the_basket": lambda q: (
            in_basket(on_plate(q, "bowl"), "red_block"),
            [on_plate(q, "bowl"), in_basket(q, "red_block")],
        ),
        "stack_the_red_block_on_the_green_block_and_put_the_bowl_in_the_basket": lambda q: (
            in_basket(stack(q), "bowl"),
            [stack(q), in_basket(q, "bowl")],
        ),
        "close_the_drawer_and_put_the_red_block_on_the_plate": lambda q: (
            on_plate(joint(q, "drawer", 0.0), "red_block"),
            [joint(q, "drawer", 0.0), on_plate(q, "red_block")],
        ),
    }
    assert set(cases) == {t.name for t in LONG}
    for name, f in cases.items():
        good, bads = f(qd(name))
        out += [(good, base + L[name], True)] + [(b, base + L[name], False) for b in bads]
    return out


def test_clutter_predicates_on_constructed_states(cenv, clutter_q0, clutter_params):
    """The jitted predicate vs the NumPy/native reference and the intended answer, incl. the
    spatial suite's identical distractor: placing it instead of the target bowl fails."""
    cases = _clutter_states(cenv, clutter_q0)
    qs = np.stack([q for q, _, _ in cases]).astype(np.float32)
    p = batching.stack_trees([clutter_params[r] for _, r, _ in cases])
    f = jax.jit(jax.vmap(lambda p, q: tasks.success(p, cenv.data_from_qpos(q))))
    got = np.asarray(f(p, jnp.asarray(qs))).tolist()
    want = [w for _, _, w in cases]
    m = cenv.mj_model
    d = mujoco.MjData(m)
    ref = []
    for q, r, _ in cases:
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        ref.append(_np_success(tasks.TASKS[CLUTTER_TASKS[r]], m, d))
    bad = [(CLUTTER_TASKS[r], w, g) for (_, r, w), g in zip(cases, got) if w != g]
    assert not bad, bad
    assert ref == want
    n_distractor = sum(1 for _, r, w in cases if not w and tasks.TASKS[CLUTTER_TASKS[r]] in SPATIAL)
    assert n_distractor >= 30  # 10 tasks x (distractor placed, both placed, initial state)


@pytest.mark.parametrize("task", NATIVE_CHECK)
def test_clutter_native_mujoco_replay_agrees(cenv, clutter_run, task):
    """Open-loop replay of the MJX servo targets in native MuJoCo (float64, its own broad phase)
    for one task per new suite: the moved objects follow the same path (SPEC §9 reports ~3 mm for
    one grasp) and the NumPy predicate holds natively at the end."""
    out = clutter_run
    r = ROLLOUT_TASKS.index(task)
    spec = tasks.TASKS[task]
    m = cenv.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = out["qpos0"][r]
    mujoco.mj_forward(m, d)
    moved = [c.a for c in spec.success if c.kind == "in_box"]
    adr = [_obj_adr(m, o) for o in moved]
    t_end = min(int(out["success"][r].argmax()) + 11, out["ctrl"].shape[1])  # a bit past success
    native, tool = [], []
    for t in range(t_end):
        d.ctrl[:] = out["ctrl"][r, t]
        for _ in range(scene.N_SUBSTEPS):
            mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        native.append(np.concatenate([d.qpos[a : a + 3] for a in adr]))
        tool.append(d.site_xpos[cenv.ids.tool_site].copy())
    native, tool = np.array(native), np.array(tool)
    mjx_pos = np.concatenate([out["qpos"][r][:t_end, a : a + 3] for a in adr], axis=1)
    assert np.abs(native - mjx_pos).max() < 0.015
    assert np.abs(tool - out["tool"][r][:t_end]).max() < 0.015
    assert _np_success(spec, m, d)
