"""The env API (SPEC §4, interfaces (A)): `reset(key) -> State`, `step(state, action) -> State`.

`Env` is a `brax.envs.base.Env` and `State` a `brax.envs.base.State` (pipeline_state = the
mjx.Data, obs, reward, done, metrics, info), so brax's wrappers (`VmapWrapper`, `EpisodeWrapper`)
and trainers take our tasks; every task is registered as `leevla_<suite>_<task>`
(`envs.register_brax_envs`, docs/ENVS.md). Pure functions that work under `jax.jit` and
`jax.vmap`. One `step` = one 20 Hz control step:

  1. sanitize the action (non-finite -> 0, clip to [-1, 1]; `envs.robot`),
  2. DLS IK -> arm servo targets, gripper command -> finger servo target,
  3. `scene.N_SUBSTEPS` x `envs.solver.step` (`mjx.step`, 5 ms each; solver settings in
     envs/scene.py),
  4. fresh kinematics for obs / predicate / next IK, render both cameras,
  5. latch `info["success"]` when the task predicate holds, advance the expert's phase tracker,
  6. divergence guard: a non-finite qpos/qvel (or |qvel| > 1e3) ends the episode as failed
     (`done = True`, `success = False`, `info["diverged"] = True`) and the physics state is rolled
     back to the last finite one, so NaNs never reach other envs of a vmapped batch or the obs.

`done` = success | diverged | step_count >= max_steps, as f32 0/1 (brax's convention: its trainers
compute `1 - done`); stepping a done env keeps simulating (callers mask, as LIBERO's evaluation
does). Observations: `observation="pixels"` (default) gives the two camera images + proprio,
`observation="state"` a flat f32 vector for RL (`Env.state_obs`). Do not vmap more than 128 envs
in one call on CPU (SPEC §9 deadlock); `envs.batching.chunked_vmap` splits larger batches.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs import base as brax_base
from flax import struct
from mujoco import mjx

from envs import ik, robot, scene, solver, tasks
from envs import render as render_lib  # the renderer (interfaces (A), docs/RENDER.md)

CAMERAS = ("agentview", "eye_in_hand")
# Geom groups drawn per camera (scene.py): the wrist camera sits inside the palm (group 2).
GEOMGROUPS = {"agentview": (1, 1, 1, 0, 0, 0), "eye_in_hand": (1, 1, 0, 0, 0, 0)}
MAX_QVEL = 1e3
OBSERVATIONS = ("pixels", "state")


@struct.dataclass
class State(brax_base.State):
    """brax's State (pipeline_state: mjx.Data); `data` names the same field, as collection and
    evaluation (which also drive toy envs whose state has a `data` field) read it."""

    @property
    def data(self) -> mjx.Data:
        return self.pipeline_state


def _replace(self: State, **updates) -> State:
    """flax's `replace`, also taking `data=` for `pipeline_state` (the `data` alias above)."""
    if "data" in updates:
        if "pipeline_state" in updates:
            raise ValueError("replace: give data= or pipeline_state=, not both (the same field)")
        updates["pipeline_state"] = updates.pop("data")
    return dataclasses.replace(self, **updates)


State.replace = _replace  # set after @struct.dataclass, which installs its own `replace`


class Env(brax_base.Env):
    """One task of a suite in the shared scene. Build with `envs.make(name)`."""

    def __init__(
        self,
        spec: tasks.TaskSpec,
        *,
        image_size: int = 64,
        expert_noise: float = 0.0,
        ik_iters: int = 2,
        render: bool = True,
        observation: str = "pixels",
    ):
        if int(image_size) <= 0:
            raise ValueError(f"image_size must be a positive int, got {image_size!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        self.observation = observation
        self.spec = spec
        self.name = spec.name
        self.instruction = spec.instruction
        self.max_steps = int(spec.max_steps)
        self.image_size = int(image_size)
        self.expert_noise = float(expert_noise)
        self.ik_iters = int(ik_iters)
        self.render_images = bool(render)
        self.scene_name = spec.scene
        self.mj_model: mujoco.MjModel = scene.load_model(spec.scene)
        self.mjx_model: mjx.Model = scene.load_mjx_model(spec.scene)
        m = self.mj_model
        self.ids = robot.RobotIds.from_model(m)
        self._site = lambda n: scene.name2id(m, "site", n)
        self._qadr = lambda n: int(m.jnt_qposadr[scene.name2id(m, "joint", n)])
        self.params = tasks.to_params(spec, self._site, self._qadr)
        self.cam_ids = {c: scene.name2id(m, "camera", c) for c in CAMERAS}
        # The scene's own joints (drawer, button, the objects' free joints: position + quaternion),
        # i.e. every qpos entry that is not the robot's, in model order (`state_obs`).
        robot_qpos = set(self.ids.arm_qpos.tolist()) | set(self.ids.finger_qpos.tolist())
        self._scene_qpos = np.array([i for i in range(m.nq) if i not in robot_qpos], np.int32)
        # Template data at the home pose (fingers open, servos holding it).
        q0 = m.qpos0.copy()
        q0[self.ids.arm_qpos] = robot.home_qpos()
        q0[self.ids.finger_qpos] = scene.FINGER_OPEN
        ctrl0 = np.zeros(m.nu)
        ctrl0[self.ids.arm_act] = robot.home_qpos()
        ctrl0[self.ids.grip_act] = scene.FINGER_OPEN
        self._qpos0 = jnp.asarray(q0, jnp.float32)
        self._ctrl0 = jnp.asarray(ctrl0, jnp.float32)
        self._data0 = scene.make_mjx_data(spec.scene)
        rest = tasks.SCENE_REST_Z[spec.scene]
        # (qpos address, number of sampled values, rest height or None for a joint) per quantity,
        # in the order of TaskParams.init_lo / init_hi (tasks.init_layout).
        self._init_slots = [
            (self._qadr(f"{n}_jnt") if n in rest else self._qadr(n), k, rest.get(n))
            for n, k in tasks.init_layout(spec.scene)
        ]

    # -- observation ---------------------------------------------------------------------------
    def camera_rays(self, data: mjx.Data, camera: str):
        """(origin [3], unit directions [H, W, 3]) of a named camera (delegates to envs.render)."""
        return render_lib.camera_rays(
            self.mjx_model, data, self._cam(camera), self.image_size, self.image_size
        )

    def render(self, data: mjx.Data, camera: str):
        """(rgb u8[H, W, 3], depth f32[H, W] (-1 = no hit), geom_id i32[H, W] (-1 = no hit))."""
        return render_lib.render(
            self.mjx_model,
            data,
            self._cam(camera),
            self.image_size,
            self.image_size,
            geomgroup=GEOMGROUPS[camera],
        )

    def _cam(self, camera: str) -> int:
        if camera not in self.cam_ids:
            raise ValueError(f"camera must be one of {CAMERAS}, got {camera!r}")
        return self.cam_ids[camera]

    def state_obs(self, data: mjx.Data) -> jax.Array:
        """f32[8 + n] = proprio (8) + the scene's joint positions: drawer, button, then per object
        its position (3) and quaternion (4) (goal scene: n = 23; clutter: n = 86). No rendering."""
        return jnp.concatenate(
            [robot.proprio(data, self.ids), data.qpos[self._scene_qpos].astype(jnp.float32)]
        )

    def _obs(self, data: mjx.Data):
        if self.observation == "state":
            return self.state_obs(data)
        s = self.image_size
        obs = {}
        for c in CAMERAS:
            if self.render_images:
                obs[f"{c}_rgb"] = self.render(data, c)[0]
            else:  # render=False (physics-only tests / benchmarks)
                obs[f"{c}_rgb"] = jnp.zeros((s, s, 3), jnp.uint8)
        obs["proprio"] = robot.proprio(data, self.ids)
        return obs

    # -- task ----------------------------------------------------------------------------------
    # Every `*_with(params, ...)` function is task-agnostic: `params` (tasks.TaskParams) carries the
    # task, so one compiled function serves all tasks of the scene and can be vmapped over tasks.
    def success(self, data: mjx.Data) -> jax.Array:
        """The task predicate (bool scalar) on data with fresh kinematics."""
        return tasks.success(self.params, data)

    def _refs(self, params, data: mjx.Data, phase: jax.Array) -> jax.Array:
        return data.site_xpos[params.wp_ref[phase], jnp.arange(3)]

    def expert_target_with(self, params, state: State) -> jax.Array:
        """Tool target [3] of the current expert phase."""
        phase = state.info["phase"]
        live = self._refs(params, state.data, phase)
        ref = jnp.where(params.wp_freeze[phase], state.info["phase_ref"], live)
        return ref + params.wp_offset[phase]

    def expert_action(self, state: State, key: jax.Array, noise: float | None = None) -> jax.Array:
        """Scripted expert action [7] (jittable). `noise` (default `self.expert_noise`) adds
        N(0, noise^2) to the six arm dims, for demonstration diversity."""
        return self.expert_action_with(self.params, state, key, noise)

    def expert_action_with(
        self, params, state: State, key: jax.Array, noise: float | None = None
    ) -> jax.Array:
        phase = state.info["phase"]
        p, r = ik.tool_pose(state.data, self.ids.tool_site)
        delta = (self.expert_target_with(params, state) - p) / ik.POS_SCALE
        n = jnp.linalg.norm(delta)
        a_pos = delta * jnp.minimum(1.0, params.wp_speed[phase] / jnp.maximum(n, 1e-9))
        a_rot = jnp.clip(
            ik.log_map(jnp.asarray(robot.R_DOWN, jnp.float32) @ r.T) / ik.ROT_SCALE, -1, 1
        )
        a = jnp.concatenate([a_pos, a_rot, params.wp_grip[phase][None]])
        noise = self.expert_noise if noise is None else noise
        eps = noise * jax.random.normal(key, (6,))
        return jnp.clip(a.at[:6].add(eps), -1.0, 1.0).astype(jnp.float32)

    def _advance_phase(self, params, info: dict, data: mjx.Data) -> dict:
        """Expert phase tracker: advance when the tool is within tol of the target (and min_steps
        spent) or the phase timed out; capture the new phase's reference positions on entry."""
        phase, t = info["phase"], info["phase_t"] + 1
        tmp = State(data, {}, jnp.zeros(()), jnp.zeros(()), {}, info)
        dist = jnp.linalg.norm(
            self.expert_target_with(params, tmp) - ik.tool_pose(data, self.ids.tool_site)[0]
        )
        done = ((dist < params.wp_tol[phase]) & (t >= params.wp_min[phase])) | (
            t >= params.wp_max[phase]
        )
        new_phase = jnp.where(done, jnp.minimum(phase + 1, params.n_phases - 1), phase)
        new_ref = jnp.where(done, self._refs(params, data, new_phase), info["phase_ref"])
        return {**info, "phase": new_phase, "phase_t": jnp.where(done, 0, t), "phase_ref": new_ref}

    # -- API -----------------------------------------------------------------------------------
    def _kinematics(self, d: mjx.Data) -> mjx.Data:
        """Positions only (no contacts): kinematics, com_pos (for mjx.jac), camlight (cameras)."""
        m = self.mjx_model
        return mjx.camlight(m, mjx.com_pos(m, mjx.kinematics(m, d)))

    def init_qpos(self, params, key: jax.Array) -> jax.Array:
        """qpos [nq] of a random initial state: uniform in [params.init_lo, params.init_hi];
        objects at rest (yaw 0) 0.5 mm above their rest height, plus dz when the scene samples one
        (3 values per object: x, y, dz; the goal scene samples x, y only)."""
        u = jax.random.uniform(
            key, params.init_lo.shape, minval=params.init_lo, maxval=params.init_hi
        )
        q, i = self._qpos0, 0
        for adr, k, rest_z in self._init_slots:
            if rest_z is None:  # a joint (drawer, button)
                q = q.at[adr].set(u[i])
            else:
                z = jnp.array([rest_z + 0.0005], jnp.float32) + (
                    u[i + 2 : i + 3] if k == 3 else 0.0
                )
                xyz = jnp.concatenate([u[i : i + 2], z])
                q = (
                    q.at[adr : adr + 3]
                    .set(xyz)
                    .at[adr + 3 : adr + 7]
                    .set(jnp.array([1.0, 0.0, 0.0, 0.0]))
                )
            i += k
        return q

    def data_from_qpos(self, qpos: jax.Array) -> mjx.Data:
        """mjx.Data at rest at `qpos` [nq], servos holding the home pose, fresh kinematics."""
        return self._kinematics(self._data0.replace(qpos=qpos, ctrl=self._ctrl0))

    def reset(self, key: jax.Array) -> State:
        return self.reset_with(self.params, key)

    def reset_with(self, params, key: jax.Array) -> State:
        d = self.data_from_qpos(self.init_qpos(params, key))
        # The step counter is not called "steps": brax's EpisodeWrapper owns info["steps"].
        info = {
            "success": jnp.array(False),
            "diverged": jnp.array(False),
            "step_count": jnp.array(0, jnp.int32),
            "phase": jnp.array(0, jnp.int32),
            "phase_t": jnp.array(0, jnp.int32),
            "phase_ref": self._refs(params, d, jnp.array(0)),
        }
        # Strongly typed float32 zeros: a weak-typed reward here would make the first jitted step
        # on a reset state compile a second variant.
        zero = jnp.zeros((), jnp.float32)
        return State(d, self._obs(d), zero, zero, {"success": zero}, info)

    def physics_step(self, d: mjx.Data, action: jax.Array) -> mjx.Data:
        """Sanitized action [7] -> next mjx.Data (with fresh kinematics)."""
        ctrl = robot.action_to_ctrl(self.mjx_model, d, self.ids, action, self.ik_iters)
        d = d.replace(ctrl=ctrl)
        d = jax.lax.fori_loop(0, scene.N_SUBSTEPS, lambda _, x: solver.step(self.mjx_model, x), d)
        return self._kinematics(d)

    def step(self, state: State, action: jax.Array) -> State:
        return self.step_with(self.params, state, action)

    def step_with(self, params, state: State, action: jax.Array) -> State:
        action = robot.sanitize_action(action)
        d_prev = state.data
        d = self.physics_step(d_prev, action)
        finite = (
            jnp.all(jnp.isfinite(d.qpos))
            & jnp.all(jnp.isfinite(d.qvel))
            & jnp.all(jnp.abs(d.qvel) < MAX_QVEL)
        )
        diverged = state.info["diverged"] | ~finite
        # Roll a diverged env back to its last configuration, at rest (NaNs never reach the obs).
        safe = d_prev.replace(
            qpos=jnp.where(jnp.isfinite(d_prev.qpos), d_prev.qpos, self._qpos0),
            qvel=jnp.zeros_like(d_prev.qvel),
        )
        d = jax.tree_util.tree_map(lambda new, old: jnp.where(finite, new, old), d, safe)
        success = (state.info["success"] | tasks.success(params, d)) & ~diverged
        steps = state.info["step_count"] + 1
        info = self._advance_phase(
            params, {**state.info, "success": success, "diverged": diverged, "step_count": steps}, d
        )
        done = success | diverged | (steps >= params.max_steps)
        return State(
            d,
            self._obs(d),
            success.astype(jnp.float32),
            done.astype(jnp.float32),
            {"success": success.astype(jnp.float32)},
            info,
        )

    # -- brax.envs.base.Env metadata -----------------------------------------------------------
    @property
    def action_size(self) -> int:
        return 7

    @property
    def observation_size(self) -> int | dict:
        """int (the state vector's length) or {name: shape} of the pixel observation."""
        if self.observation == "state":
            return 8 + len(self._scene_qpos)
        s = self.image_size
        return {"agentview_rgb": (s, s, 3), "eye_in_hand_rgb": (s, s, 3), "proprio": (8,)}

    @property
    def backend(self) -> str:
        return "mjx"


# Importing the env registers every task with brax (`brax.envs.get_environment`).
import envs as _envs  # noqa: E402  (the package is initialized before this module)

_envs.register_brax_envs()
