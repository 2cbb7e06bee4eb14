"""The arm + gripper: ids, home pose, action sanitization, action -> actuator controls, proprio.

Action (SPEC §4, LIBERO/OSC): a [7] = (dpos [3] in units of 0.05 m, daxis-angle [3] in units of
0.5 rad, gripper: -1 open ... +1 close). Sanitization (documented contract): every non-finite
entry (NaN, +-inf) becomes 0 (= "hold still" for dims 0-5, "half open" for the gripper), then
everything is clipped to [-1, 1]; the physics never sees a non-finite or out-of-range command.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs import ik, scene

# Tool pointing straight down, fingers closing along world x (yaw 0): R = Rx(pi).
R_DOWN = np.diag([1.0, -1.0, -1.0])
HOME_TOOL_POS = (0.0, -0.12, 0.26)
_HOME_SEED = (0.0, -0.6, -1.6, -0.94, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class RobotIds:
    """Static indices into the scene model (python ints / int arrays, safe to close over in jit)."""

    arm_qpos: np.ndarray  # [6]
    arm_dof: np.ndarray  # [6]
    finger_qpos: np.ndarray  # [2]
    tool_site: int
    tool_body: int
    arm_act: np.ndarray  # [6]
    grip_act: int

    @staticmethod
    def from_model(m: mujoco.MjModel) -> "RobotIds":
        jid = [scene.name2id(m, "joint", n) for n in scene.ARM_JOINTS]
        fid = [scene.name2id(m, "joint", n) for n in scene.FINGER_JOINTS]
        site = scene.name2id(m, "site", "tool")
        return RobotIds(
            arm_qpos=np.array([m.jnt_qposadr[j] for j in jid]),
            arm_dof=np.array([m.jnt_dofadr[j] for j in jid]),
            finger_qpos=np.array([m.jnt_qposadr[j] for j in fid]),
            tool_site=site,
            tool_body=int(m.site_bodyid[site]),
            arm_act=np.array([scene.name2id(m, "actuator", n) for n in scene.ARM_JOINTS]),
            grip_act=scene.name2id(m, "actuator", "gripper"),
        )


def native_ik(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    ids: RobotIds,
    p_t,
    r_t,
    *,
    iters=200,
    damping=0.05,
    tol=1e-6,
) -> np.ndarray:
    """Plain NumPy + native MuJoCo DLS IK (the independent reference for the JAX controller).
    Modifies d.qpos in place; returns the final pose error [6]."""
    p_t, r_t = np.asarray(p_t, float), np.asarray(r_t, float)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    err = np.zeros(6)
    for _ in range(iters):
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        p = d.site_xpos[ids.tool_site]
        r = d.site_xmat[ids.tool_site].reshape(3, 3)
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, (r_t @ r.T).ravel())
        rv = np.zeros(3)
        mujoco.mju_quat2Vel(rv, q, 1.0)
        err = np.concatenate([p_t - p, rv])
        if np.linalg.norm(err) < tol:
            break
        mujoco.mj_jacSite(m, d, jacp, jacr, ids.tool_site)
        j = np.concatenate([jacp[:, ids.arm_dof], jacr[:, ids.arm_dof]])
        dq = j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(6), err)
        d.qpos[ids.arm_qpos] += np.clip(dq, -0.5, 0.5)
    return err


@functools.lru_cache(maxsize=None)
def home_qpos() -> np.ndarray:
    """Arm joints [6] that put the tool at HOME_TOOL_POS pointing down (solved once, natively)."""
    m = scene.load_model()
    ids = RobotIds.from_model(m)
    d = mujoco.MjData(m)
    d.qpos[ids.arm_qpos] = _HOME_SEED
    err = native_ik(m, d, ids, HOME_TOOL_POS, R_DOWN)
    if np.linalg.norm(err) > 1e-4:
        raise RuntimeError(f"home pose IK did not converge: error {err}")
    return d.qpos[ids.arm_qpos].copy()


def sanitize_action(action: jax.Array) -> jax.Array:
    """[7] -> [7]: non-finite -> 0, then clip to [-1, 1] (see module docstring)."""
    action = jnp.asarray(action, jnp.float32)
    if action.shape != (7,):
        raise ValueError(f"action must have shape (7,), got {action.shape}")
    return jnp.clip(jnp.where(jnp.isfinite(action), action, 0.0), -1.0, 1.0)


def gripper_ctrl(g: jax.Array) -> jax.Array:
    """Gripper command in [-1, 1] -> finger servo target: -1 -> open, +1 -> closed (force-limited)."""
    return scene.FINGER_OPEN * (1.0 - g) / 2.0 + scene.FINGER_CLOSED_CMD * (1.0 + g) / 2.0


def action_to_ctrl(
    m: mjx.Model, d: mjx.Data, ids: RobotIds, action: jax.Array, ik_iters: int = 2
) -> jax.Array:
    """Sanitized action [7] -> ctrl [nu]. `d` must hold fresh kinematics + com_pos."""
    p, r = ik.tool_pose(d, ids.tool_site)
    p_t, r_t = ik.target_pose(p, r, action)
    q_arm, _ = ik.solve_ik(
        m,
        d,
        p_t,
        r_t,
        site_id=ids.tool_site,
        body_id=ids.tool_body,
        qpos_ids=jnp.asarray(ids.arm_qpos),
        dof_ids=jnp.asarray(ids.arm_dof),
        iters=ik_iters,
    )
    ctrl = d.ctrl.at[jnp.asarray(ids.arm_act)].set(q_arm)
    return ctrl.at[ids.grip_act].set(gripper_ctrl(action[6]))


ORI_REFERENCE_AXIS = (1.0, 0.0, 0.0)


def canonical_rotvec(w: jax.Array, ref=ORI_REFERENCE_AXIS) -> jax.Array:
    """The rotation vector [3] of the same rotation as `w`, continuous around half-turns.

    A tool pointing down is a rotation by ~pi, where log_map's axis (angle in [0, pi]) flips sign
    under tiny tilts: the proprio would jump between (+pi, 0, 0) and (-pi, 0, 0) (measured on the
    goal demos: q01/q99 of that dim were -pi/+pi). For angles > pi/2 whose axis points away from
    `ref`, this returns the equivalent vector (angle - 2 pi) * axis (the same rotation, magnitude
    in (pi, 3 pi / 2)), so the axis always lies in ref's half-space and the vector is continuous
    through pi. Rotations of <= pi/2 (not reached by a tool that points down) are left unchanged.
    """
    ang = jnp.linalg.norm(w)
    flip = (ang > jnp.pi / 2) & (jnp.dot(w, jnp.asarray(ref, w.dtype)) < 0)
    return jnp.where(flip, w * (1.0 - 2.0 * jnp.pi / jnp.maximum(ang, 1e-9)), w)


def proprio(d: mjx.Data, ids: RobotIds) -> jax.Array:
    """[8] = tool position (3), tool orientation (3), finger joint positions (2) (SPEC §5).

    The orientation is an axis-angle vector of the tool frame in the world frame (LIBERO's
    `ee_ori`), canonicalized by `canonical_rotvec` so that it does not flip sign at the
    tool-down half-turn."""
    p, r = ik.tool_pose(d, ids.tool_site)
    ori = canonical_rotvec(ik.log_map(r))
    return jnp.concatenate([p, ori, d.qpos[jnp.asarray(ids.finger_qpos)]]).astype(jnp.float32)
