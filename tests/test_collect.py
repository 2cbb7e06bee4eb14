"""envs/collect.py (vmapped expert rollouts) + leevla_jax/data/collection.py (-> LIBERO-layout
files) -> loader, checked against a plain per-step Python loop over the same env; success
filtering, bounded retries, rerun skips.

A tiny point-mass env implementing the env API (shared interface (A)) keeps this fast; the real
scenes are exercised by `test_collect_real_env_round_trip` once `envs.SUITES` exists."""

from __future__ import annotations

import json
import os

import h5py

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from flax import struct

from envs.collect import replay_key, task_key
from leevla_jax.data import LiberoDataset, LoaderConfig, collection, inspect_task_file, read_demo

_XML = """<mujoco><worldbody><body><joint name="j0" type="hinge"/><geom size=".1"/>
<body><joint name="j1" type="hinge"/><geom size=".1"/></body></body></worldbody></mujoco>"""


@struct.dataclass
class _Data:
    time: jax.Array
    qpos: jax.Array  # [6] = point position (3), target (3)
    qvel: jax.Array


@struct.dataclass
class _State:
    data: _Data
    obs: dict
    reward: jax.Array
    done: jax.Array
    metrics: dict
    info: dict


@struct.dataclass
class _Params:
    centre: jax.Array  # f32[3] centre of the target distribution (differs per task)
    max_steps: jax.Array  # i32[]
    wp_tol: jax.Array  # f32[2] the expert's phase tolerances (DART gate): far (coarse), near


PHASE_TOL = (0.02, 0.005)  # phase 0 (far from the target): perturbed by DART; phase 1: not
NEAR = 0.1


def _phase(qpos):
    return (jnp.linalg.norm(qpos[3:] - qpos[:3]) < NEAR).astype(jnp.int32)


class PointEnv:
    """A 3-D point moved by action[:3] * 0.05 m towards a random target around the task's
    centre. The proportional expert saturates at 0.05 m per step and `max_steps` is short, so
    far targets fail. Exposes both the interface-(A) API and the task-agnostic `*_with` API of
    envs/env.py (one compiled rollout for all tasks; rendering from qpos)."""

    def __init__(
        self, centre=0.0, image_size=6, max_steps=6, instruction="reach the red dot", render=True
    ):
        self.image_size, self.max_steps, self.instruction = image_size, max_steps, instruction
        self.render_images = render
        self.mj_model = mujoco.MjModel.from_xml_string(_XML)
        self.params = _Params(
            centre=jnp.full((3,), centre, jnp.float32),
            max_steps=jnp.asarray(max_steps, jnp.int32),
            wp_tol=jnp.asarray(PHASE_TOL, jnp.float32),
        )

    def render(self, data, camera):
        h = self.image_size
        q = data.qpos
        yy, xx = jnp.mgrid[0:h, 0:h]
        base = jnp.abs(q[0]) * 997 + jnp.abs(q[1]) * 613 + yy * 7 + xx * 3
        rgb = (jnp.floor(jnp.stack([base, base + q[2] * 311, base + q[3] * 101], -1)) % 256).astype(
            jnp.uint8
        )
        if camera == "eye_in_hand":
            rgb = 255 - rgb
        return rgb, jnp.zeros((h, h)), jnp.zeros((h, h), jnp.int32)

    def data_from_qpos(self, qpos):
        return _Data(time=jnp.zeros(()), qpos=qpos, qvel=jnp.zeros(2))

    def _obs(self, data, grip):
        h = self.image_size
        if self.render_images:
            agent, wrist = self.render(data, "agentview")[0], self.render(data, "eye_in_hand")[0]
        else:
            agent = wrist = jnp.zeros((h, h, 3), jnp.uint8)
        proprio = jnp.concatenate(
            [data.qpos[:3], jnp.array([0.1, 0.2, 0.3]), jnp.stack([grip, -grip])]
        )
        return {
            "agentview_rgb": agent,
            "eye_in_hand_rgb": wrist,
            "proprio": proprio.astype(jnp.float32),
        }

    def reset_with(self, params, key):
        target = params.centre + jax.random.uniform(key, (3,), minval=-0.4, maxval=0.4)
        data = _Data(
            time=jnp.zeros(()), qpos=jnp.concatenate([jnp.zeros(3), target]), qvel=jnp.zeros(2)
        )
        return _State(
            data=data,
            obs=self._obs(data, jnp.float32(0.04)),
            reward=jnp.array(0.0),
            done=jnp.zeros((), bool),
            metrics={},
            info={"success": jnp.zeros((), bool), "phase": _phase(data.qpos)},
        )

    def step_with(self, params, state, action):
        q = state.data.qpos
        pos = q[:3] + 0.05 * jnp.clip(action[:3], -1, 1)
        success = state.info["success"] | (jnp.linalg.norm(pos - q[3:]) < 0.03)
        grip = jnp.where(action[6] > 0, 0.0, 0.04).astype(jnp.float32)
        data = _Data(
            time=state.data.time + 0.05, qpos=jnp.concatenate([pos, q[3:]]), qvel=action[:2]
        )
        return _State(
            data=data,
            obs=self._obs(data, grip),
            reward=success.astype(jnp.float32),
            done=success,
            metrics={},
            info={"success": success, "phase": _phase(data.qpos)},
        )

    def expert_action_with(self, params, state, key):
        q = state.data.qpos
        d = (q[3:] - q[:3]) / 0.05
        return jnp.concatenate([jnp.clip(d, -1, 1), jnp.zeros(3), jnp.ones(1)]).astype(jnp.float32)

    def reset(self, key):
        return self.reset_with(self.params, key)

    def step(self, state, action):
        return self.step_with(self.params, state, action)

    def expert_action(self, state, key):
        return self.expert_action_with(self.params, state, key)


class GenericPointEnv:
    """The same env through interface (A) only (no *_with API): the generic collection path."""

    def __init__(self, **kw):
        self._e = PointEnv(**kw)
        self.image_size, self.max_steps = self._e.image_size, self._e.max_steps
        self.instruction, self.mj_model = self._e.instruction, self._e.mj_model

    def reset(self, key):
        return self._e.reset(key)

    def step(self, state, action):
        return self._e.step(state, action)

    def expert_action(self, state, key):
        return self._e.expert_action(state, key)


CENTRES = {"reach_a": 0.0, "reach_b": 0.2}
SUITES = {"toy": ["reach_a", "reach_b"]}


def _make(task, image_size=6, render=True):
    return PointEnv(
        centre=CENTRES[task],
        image_size=image_size,
        render=render,
        instruction=f"reach the dot of {task}",
    )


def _make_generic(task, image_size=6):
    return GenericPointEnv(
        centre=CENTRES[task], image_size=image_size, instruction=f"reach the dot of {task}"
    )


def replay_episode(env, seed, noise, task, attempt, dart=0.0):
    """Plain Python loop, one step at a time, through interface (A) only. -> [(obs, label,
    executed)] of a successful episode, else None. DART: the executed action is the label plus
    N(0, dart²) on dims 0-2 (key fold_in(noise key, 1)) while the point is far from its target."""
    k_reset, k = jax.random.split(jax.random.fold_in(task_key(seed, task), attempt))
    state = env.reset(k_reset)
    frames = []
    for _ in range(env.max_steps):
        k, k_exp, k_noise = jax.random.split(k, 3)
        a = np.array(env.expert_action(state, k_exp), np.float32)
        a[:3] += noise * np.asarray(jax.random.normal(k_noise, (7,)))[:3]
        a = np.clip(a, -1, 1)
        q = np.asarray(state.data.qpos)
        executed = a.copy()
        if dart > 0 and np.linalg.norm(q[3:] - q[:3]) >= NEAR:
            eps = np.asarray(jax.random.normal(jax.random.fold_in(k_noise, 1), (3,)))
            executed[:3] = np.clip(a[:3] + dart * eps, -1, 1)
        frames.append((jax.device_get(state.obs), a, executed))
        state = env.step(state, jnp.asarray(executed))
        if bool(state.info["success"]):
            return frames
    return None


@pytest.fixture(scope="module", params=["shared", "generic"])
def collected(request, tmp_path_factory):
    out = tmp_path_factory.mktemp("collect_" + request.param)
    make = _make if request.param == "shared" else _make_generic
    # segment=4 < max_steps=6: episodes span segments while finished slots are recycled.
    summary = collection.collect_suite(
        "toy",
        5,
        str(out),
        seed=1,
        image_size=6,
        batch=8,
        action_noise=0.1,
        make_env=make,
        suites=SUITES,
        progress=False,
        segment=4,
    )
    return out, summary, request.param


def test_collect_round_trip_equals_plain_loop(collected):
    out, summary, path_kind = collected
    assert [t.task for t in summary.tasks] == ["reach_a", "reach_b"]
    for t in summary.tasks:
        assert t.complete and t.demos == 5 and not t.skipped
        assert t.failures > 0  # the expert fails on far targets: those episodes are dropped
        info = inspect_task_file(t.path)
        assert os.path.basename(t.path) == f"{t.task}_demo.hdf5"
        assert info.language_instruction == f"reach the dot of {t.task}"
        env = _make(t.task)
        with h5py.File(t.path, "r") as f:
            kept = [int(f[f"data/{d.name}"].attrs["attempt"]) for d in info.demos]
        for d, attempt in zip(info.demos, kept):
            ref = replay_episode(env, 1, 0.1, t.task, attempt)
            assert ref is not None, "a kept episode must succeed in the plain loop"
            got = read_demo(t.path, d.name)
            assert len(got["actions"]) == len(ref) and "executed_actions" not in got
            np.testing.assert_allclose(got["actions"], np.stack([r[1] for r in ref]), atol=1e-5)
            for key in ("agentview_rgb", "eye_in_hand_rgb"):
                np.testing.assert_array_equal(got[f"obs/{key}"], np.stack([r[0][key] for r in ref]))
            prop = np.stack([r[0]["proprio"] for r in ref])
            np.testing.assert_allclose(got["obs/ee_pos"], prop[:, :3], atol=1e-6)
            np.testing.assert_allclose(got["obs/gripper_states"], prop[:, 6:], atol=1e-6)
            assert got["dones"][-1] == 1 and got["dones"][:-1].sum() == 0
        # Kept = the first 5 successful attempts in attempt order (unbiased selection).
        succ = [n for n in range(t.attempts) if replay_episode(env, 1, 0.1, t.task, n) is not None]
        assert kept == succ[:5], (kept, succ)


def test_dart_collection_records_labels_and_executes_perturbed_actions(tmp_path):
    """dart_noise: `actions` are the expert's labels at the visited states, `executed_actions`
    what was stepped (perturbed only in the coarse phase), both equal to the plain loop's; the
    file is stamped and not reused for another dart_noise; the generic path without phase
    tolerances refuses it."""
    kw = dict(seed=1, image_size=6, batch=8, action_noise=0.1, suites=SUITES, progress=False)
    res = collection.collect_suite(
        "toy", 3, str(tmp_path), make_env=_make, tasks=["reach_a"], dart_noise=0.3, **kw
    ).tasks[0]
    assert res.complete
    info = inspect_task_file(res.path)
    env, perturbed = _make("reach_a"), 0
    with h5py.File(res.path, "r") as f:
        kept = [int(f[f"data/{d.name}"].attrs["attempt"]) for d in info.demos]
        assert json.loads(f["data"].attrs["env_args"])["env_kwargs"]["dart_noise"] == 0.3
    for d, attempt in zip(info.demos, kept):
        ref = replay_episode(env, 1, 0.1, "reach_a", attempt, dart=0.3)
        got = read_demo(res.path, d.name)
        np.testing.assert_allclose(got["actions"], np.stack([r[1] for r in ref]), atol=1e-5)
        np.testing.assert_allclose(
            got["executed_actions"], np.stack([r[2] for r in ref]), atol=1e-5
        )
        perturbed += int(np.sum(np.any(got["executed_actions"] != got["actions"], axis=1)))
    assert perturbed > 0
    instruction = info.language_instruction
    assert collection.incomplete_reason(res.path, 3, 6, instruction, 0.3) is None
    assert "dart_noise" in collection.incomplete_reason(res.path, 3, 6, instruction, 0.0)
    with h5py.File(res.path, "r+") as f:  # a stamp that is not a number: recollected, no crash
        args = json.loads(f["data"].attrs["env_args"])
        args["env_kwargs"]["dart_noise"] = "x"
        f["data"].attrs["env_args"] = json.dumps(args)
    assert "dart_noise 'x'" in collection.incomplete_reason(res.path, 3, 6, instruction, 0.3)
    with pytest.raises(ValueError, match="dart_noise needs"):
        collection.collect_suite(
            "toy", 1, str(tmp_path / "g"), make_env=_make_generic, dart_noise=0.3, **kw
        )


def test_collected_files_feed_the_loader(collected):
    out, _, _ = collected
    ds = LiberoDataset(os.path.join(out, "toy"), LoaderConfig(image_size=6, chunk=3))
    assert ds.num_frames > 0 and len(ds.files) == 2
    b = ds.get_batch([0, 1, 2, ds.num_frames - 1])
    assert b["agentview_rgb"].shape == (4, 6, 6, 3) and b["actions"].shape == (4, 3, 7)


def test_rerun_skips_complete_tasks(collected):
    out, first, kind = collected
    make = _make if kind == "shared" else _make_generic
    mtimes = {t.path: os.path.getmtime(t.path) for t in first.tasks}
    again = collection.collect_suite(
        "toy",
        5,
        str(out),
        seed=1,
        image_size=6,
        batch=8,
        make_env=make,
        suites=SUITES,
        progress=False,
    )
    assert all(t.skipped for t in again.tasks)
    assert {t.path: os.path.getmtime(t.path) for t in again.tasks} == mtimes
    # Asking for more demos than a file holds makes it incomplete -> recollected.
    more = collection.collect_suite(
        "toy",
        6,
        str(out),
        seed=1,
        image_size=6,
        batch=8,
        tasks=["reach_a"],
        make_env=make,
        suites=SUITES,
        progress=False,
    )
    assert not more.tasks[0].skipped and len(inspect_task_file(more.tasks[0].path).demos) == 6
    # A file of an older collection (other noise / proprio semantics) is not reused.
    path = more.tasks[0].path
    assert (
        collection.incomplete_reason(path, 6, 6, inspect_task_file(path).language_instruction)
        is None
    )
    with h5py.File(path, "r+") as f:
        args = json.loads(f["data"].attrs["env_args"])
        args["env_kwargs"]["collection_version"] = collection.COLLECTION_VERSION - 1
        f["data"].attrs["env_args"] = json.dumps(args)
    assert (
        collection.incomplete_reason(path, 6, 6, inspect_task_file(path).language_instruction)
        is not None
    )


def test_bounded_attempts_and_errors(tmp_path):
    hard = {"toy": ["reach_a"]}
    make = lambda task, image_size=6, render=True: PointEnv(max_steps=1, render=render)
    res = collection.collect_suite(
        "toy",
        4,
        str(tmp_path),
        batch=8,
        make_env=make,
        suites=hard,
        progress=False,
        max_attempts_factor=4.0,
    ).tasks[0]
    assert res.attempts == 16 and not res.complete and res.demos < 4
    with pytest.raises(ValueError, match="128"):
        collection.collect_suite(
            "toy", 2, str(tmp_path / "b"), batch=129, make_env=_make, suites=SUITES, progress=False
        )
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        collection.collect_suite("nope", 1, str(tmp_path), make_env=_make, suites=SUITES)


@pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="compiles the real MJX scene (minutes on 2 cores); set LEEVLA_SLOW_TESTS=1",
)
def test_collect_real_env_round_trip(tmp_path):
    """2 demos of one real task at 16x16 (shared path: physics without rendering, frames rendered
    from qpos) -> file; replaying the recorded actions through the env's own jitted reset/step
    reproduces the recorded observations, and the task succeeds at the last frame."""
    import envs

    suite = "goal" if "goal" in envs.SUITES else next(iter(envs.SUITES))
    task = envs.SUITES[suite][0]
    summary = collection.collect_suite(
        suite,
        2,
        str(tmp_path),
        image_size=16,
        batch=4,
        tasks=[task],
        progress=False,
        max_attempts_factor=2.0,
    )
    res = summary.tasks[0]
    assert res.demos >= 1, f"expert never succeeded on {task}: {res}"
    env = envs.make(task, image_size=16)
    got = read_demo(res.path, 0)
    with h5py.File(res.path, "r") as f:
        attempt = int(f["data/demo_0"].attrs["attempt"])
    k_reset, _ = replay_key(0, task, attempt)
    state = jax.jit(env.reset)(k_reset)
    step = jax.jit(env.step)
    for t in range(len(got["actions"])):
        img = np.asarray(state.obs["agentview_rgb"]).astype(int)
        # Same kinematics + renderer, separately compiled: allow rare +-1 rounding differences.
        assert np.mean(np.abs(img - got["obs/agentview_rgb"][t])) < 0.05
        np.testing.assert_allclose(
            np.asarray(state.obs["proprio"][:3]), got["obs/ee_pos"][t], atol=1e-4
        )
        state = step(state, jnp.asarray(got["actions"][t], jnp.float32))
    assert bool(state.info["success"])
