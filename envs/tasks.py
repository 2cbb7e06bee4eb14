"""Tasks as data: instruction + initial-state ranges + success conditions + expert skills (SPEC §4).

A `TaskSpec` is everything that distinguishes one task from another in the shared scene:
  - `instruction`: the language goal;
  - `init`: uniform ranges for the object positions (x, y; objects rest on the table) and for
    articulated joints (drawer, button), applied on top of `DEFAULT_INIT`;
  - `success`: a tuple of `Condition`s that must all hold (jittable functions of mjx.Data);
  - `expert`: the waypoint list from `envs.skills` primitives;
  - `max_steps`: evaluation horizon = longest expert episode over 100 initial states plus a
    margin (measured by `bench/envs.py`, see docs/ENVS.md).

Object yaw is not randomized (blocks and bowl stay axis-aligned; the fixed-yaw expert grasps
across x); fixtures (plate, basket, cabinet, button, push zone) have a fixed layout, as the
scene of LIBERO-Goal does.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import scene, skills
from envs.skills import Waypoint

# Default initial-state ranges: name -> ((x_lo, x_hi), (y_lo, y_hi)) for objects, (lo, hi) joints.
DEFAULT_INIT: Mapping[str, tuple] = {
    "red_block": ((-0.04, 0.04), (-0.16, -0.10)),
    "green_block": ((0.10, 0.16), (-0.10, -0.06)),
    "bowl": ((-0.08, 0.0), (0.02, 0.07)),
    "drawer": (0.0, 0.02),
    "button": (0.0, 0.0),
}
OBJECT_REST_Z = {"red_block": scene.BLOCK_HALF, "green_block": scene.BLOCK_HALF,
                 "bowl": scene.BOWL_HALF[2]}


@dataclasses.dataclass(frozen=True)
class Condition:
  """One jittable success condition. kinds:
    "in_box":  site `a` centre within +-half[0:2] of site `b` (xy) and b.z + z_lo <= a.z <= b.z + z_hi
    "joint_lt" / "joint_gt": joint `a` position < / > value
  """
  kind: str
  a: str
  b: str = "world"
  half: tuple[float, float] = (0.0, 0.0)
  z_lo: float = 0.0
  z_hi: float = 0.0
  value: float = 0.0


def on_top(obj: str, surface: str, half_xy, obj_half_z: float, tol: float = 0.012) -> Condition:
  """`obj` resting on the surface whose top centre is site `surface`."""
  return Condition("in_box", obj, surface, tuple(half_xy), obj_half_z - tol, obj_half_z + tol)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
  name: str
  instruction: str
  expert: tuple[Waypoint, ...]
  success: tuple[Condition, ...]
  init: Mapping[str, tuple] = dataclasses.field(default_factory=dict)
  max_steps: int = 300

  def init_ranges(self) -> dict:
    return {**DEFAULT_INIT, **self.init}




# ---------------------------------------------------------------------------------------------
# The goal suite (LIBERO-Goal style: one scene, ten goals).
_B = scene.BLOCK_HALF
_BZ = scene.BOWL_HALF[2]
_PLATE_XY = (scene.PLATE_HALF[0] - 0.01, scene.PLATE_HALF[1] - 0.01)
_BASKET_XY = (scene.BASKET_INNER - 0.01, scene.BASKET_INNER - 0.01)
_DRAWER_OPEN_TO = (0.0, -scene.HANDLE_STANDOFF - 0.15 + scene.HANDLE_STANDOFF / 2, scene.HANDLE_Z)
_DRAWER_CLOSE_TO = (0.0, -scene.HANDLE_STANDOFF - scene.HANDLE_STANDOFF / 2 + 0.012, scene.HANDLE_Z)


def _in_basket(obj: str, half_z: float) -> Condition:
  return Condition("in_box", obj, "basket", _BASKET_XY, half_z - 0.012, half_z + 0.012)


GOAL_TASKS: tuple[TaskSpec, ...] = (
    TaskSpec(
        "open_the_drawer", "open the drawer of the cabinet",
        tuple(skills.pull("handle", "cabinet", _DRAWER_OPEN_TO)),
        (Condition("joint_gt", "drawer", value=0.12),), max_steps=120),
    TaskSpec(
        "close_the_drawer", "close the drawer of the cabinet",
        tuple(skills.push_handle("handle", "cabinet", _DRAWER_CLOSE_TO)),
        (Condition("joint_lt", "drawer", value=0.01),), init={"drawer": (0.12, 0.15)},
        max_steps=120),
    TaskSpec(
        "press_the_button", "press the button",
        tuple(skills.press("button", depth=0.02)),
        (Condition("joint_lt", "button", value=-0.01),), max_steps=100),
    TaskSpec(
        "put_the_red_block_on_the_plate", "put the red block on the plate",
        tuple(skills.pick_and_place("red_block", "plate", _B + 0.006)),
        (on_top("red_block", "plate", _PLATE_XY, _B),), max_steps=220),
    TaskSpec(
        "put_the_bowl_on_the_plate", "put the bowl on the plate",
        tuple(skills.pick_and_place("bowl", "plate", _BZ + 0.006)),
        (on_top("bowl", "plate", _PLATE_XY, _BZ),), max_steps=220),
    TaskSpec(
        "put_the_green_block_in_the_basket", "put the green block in the basket",
        tuple(skills.pick_and_place("green_block", "basket", _B + 0.01)),
        (_in_basket("green_block", _B),), max_steps=220),
    TaskSpec(
        "put_the_red_block_in_the_basket", "put the red block in the basket",
        tuple(skills.pick_and_place("red_block", "basket", _B + 0.01)),
        (_in_basket("red_block", _B),), max_steps=220),
    TaskSpec(
        "put_the_bowl_in_the_basket", "put the bowl in the basket",
        tuple(skills.pick_and_place("bowl", "basket", _BZ + 0.01)),
        (_in_basket("bowl", _BZ),), max_steps=220),
    TaskSpec(
        "stack_the_red_block_on_the_green_block", "stack the red block on the green block",
        tuple(skills.pick_and_place("red_block", "green_block", 2 * _B + 0.006)),
        (Condition("in_box", "red_block", "green_block", (0.015, 0.015), 2 * _B - 0.008,
                   2 * _B + 0.008),), max_steps=220),
    TaskSpec(
        "push_the_green_block_to_the_yellow_zone", "push the green block to the yellow zone",
        tuple(skills.push("green_block", "zone")),
        (Condition("in_box", "green_block", "zone", (scene.ZONE_HALF - 0.01, scene.ZONE_HALF - 0.01),
                   _B - 0.01, _B + 0.01),), max_steps=160),
)

SUITE_TASKS: dict[str, tuple[TaskSpec, ...]] = {"goal": GOAL_TASKS}
TASKS: dict[str, TaskSpec] = {t.name: t for suite in SUITE_TASKS.values() for t in suite}




# ---------------------------------------------------------------------------------------------
# Tasks as arrays: one compiled step/reset serves every task (and a suite can be vmapped over).
MAX_PHASES = 16
MAX_CONDS = 4
INIT_NAMES = tuple(DEFAULT_INIT)  # fixed order of the sampled quantities
_KIND = {"in_box": 1, "joint_lt": 2, "joint_gt": 3}


@struct.dataclass
class TaskParams:
  """Array form of a TaskSpec (same shapes for every task of the scene), a pytree.

  Waypoints are padded to MAX_PHASES by repeating the last one; conditions padded with kind 0
  (always true)."""
  wp_ref: jax.Array  # i32[P, 3]
  wp_offset: jax.Array  # f32[P, 3]
  wp_grip: jax.Array  # f32[P]
  wp_freeze: jax.Array  # bool[P]
  wp_tol: jax.Array  # f32[P]
  wp_min: jax.Array  # i32[P]
  wp_max: jax.Array  # i32[P]
  wp_speed: jax.Array  # f32[P]
  n_phases: jax.Array  # i32[]
  c_kind: jax.Array  # i32[K]
  c_a: jax.Array  # i32[K] site id (in_box) or qpos address (joint_*)
  c_b: jax.Array  # i32[K] site id
  c_half: jax.Array  # f32[K, 2]
  c_zlo: jax.Array  # f32[K]
  c_zhi: jax.Array  # f32[K]
  c_value: jax.Array  # f32[K]
  init_lo: jax.Array  # f32[D] over the flattened INIT_NAMES quantities
  init_hi: jax.Array  # f32[D]
  max_steps: jax.Array  # i32[]


def to_params(spec: TaskSpec, site_id, qpos_adr) -> TaskParams:
  """Compiles a TaskSpec against the scene model (name lookups raise KeyError naming the name)."""
  wps = skills.compile_waypoints(spec.expert, site_id)
  p = len(wps.grip)
  if p > MAX_PHASES:
    raise ValueError(f"task {spec.name!r} has {p} expert phases > MAX_PHASES={MAX_PHASES}")
  pad = lambda x: np.concatenate([x, np.repeat(x[-1:], MAX_PHASES - p, axis=0)])
  if len(spec.success) > MAX_CONDS or not spec.success:
    raise ValueError(f"task {spec.name!r} needs 1..{MAX_CONDS} success conditions")
  k = MAX_CONDS
  kind, ca, cb = np.zeros(k, np.int32), np.zeros(k, np.int32), np.zeros(k, np.int32)
  half, zlo, zhi, val = np.zeros((k, 2), np.float32), np.zeros(k, np.float32), np.zeros(k, np.float32), np.zeros(k, np.float32)
  for i, c in enumerate(spec.success):
    if c.kind not in _KIND:
      raise ValueError(f"unknown condition kind {c.kind!r} in task {spec.name!r}")
    kind[i] = _KIND[c.kind]
    if c.kind == "in_box":
      ca[i], cb[i] = site_id(c.a), site_id(c.b)
    else:
      ca[i] = qpos_adr(c.a)
    half[i], zlo[i], zhi[i], val[i] = c.half, c.z_lo, c.z_hi, c.value
  ranges = spec.init_ranges()
  unknown = set(ranges) - set(INIT_NAMES)
  if unknown:
    raise KeyError(f"task {spec.name!r}: unknown init entries {sorted(unknown)}; known: {INIT_NAMES}")
  lo, hi = [], []
  for n in INIT_NAMES:
    r = np.asarray(ranges[n], np.float32)
    r = r if r.ndim == 2 else r[None]
    if np.any(r[:, 0] > r[:, 1]):
      raise ValueError(f"task {spec.name!r}: init range of {n!r} has lo > hi: {r.tolist()}")
    lo += list(r[:, 0]); hi += list(r[:, 1])
  j = jnp.asarray
  return TaskParams(
      wp_ref=j(pad(wps.ref)), wp_offset=j(pad(wps.offset)), wp_grip=j(pad(wps.grip)),
      wp_freeze=j(pad(wps.freeze)), wp_tol=j(pad(wps.tol)), wp_min=j(pad(wps.min_steps)),
      wp_max=j(pad(wps.max_steps)), wp_speed=j(pad(wps.speed)), n_phases=j(p, jnp.int32),
      c_kind=j(kind), c_a=j(ca), c_b=j(cb), c_half=j(half), c_zlo=j(zlo), c_zhi=j(zhi),
      c_value=j(val), init_lo=j(np.array(lo, np.float32)), init_hi=j(np.array(hi, np.float32)),
      max_steps=j(spec.max_steps, jnp.int32))


def success(params: TaskParams, d) -> jax.Array:
  """The task predicate: bool scalar, all conditions hold on mjx.Data `d` (fresh kinematics)."""
  pa, pb = d.site_xpos[params.c_a % d.site_xpos.shape[0]], d.site_xpos[params.c_b]  # [K, 3]
  dz = pa[:, 2] - pb[:, 2]
  in_box = (jnp.all(jnp.abs(pa[:, :2] - pb[:, :2]) <= params.c_half, axis=-1)
            & (dz >= params.c_zlo) & (dz <= params.c_zhi))
  q = d.qpos[params.c_a]
  ok = jnp.select([params.c_kind == 1, params.c_kind == 2, params.c_kind == 3],
                  [in_box, q < params.c_value, q > params.c_value], True)
  return jnp.all(ok)


def stack_params(ps) -> TaskParams:
  """Stacks TaskParams along a new leading axis (to vmap over the tasks of a suite)."""
  return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *ps)
