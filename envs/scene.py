"""The tabletop scene shared by the `goal` suite: a UR5-like arm, a parallel gripper and fixtures.

Everything is authored from MJX-friendly primitives (boxes, capsules, planes; no cylinders,
SPEC §9) and follows the measured recipe of SPEC §9 for real-contact grasping: gravity-compensated
capsule links, position servos kp=400 with 40 N·m·s/rad damping, two slide fingers coupled by an
`<equality><joint>` and one force-limited position actuator, box finger pads with friction 1.5,
solimp "0.95 0.99 0.001", solref "0.005 1", timestep 0.005, pyramidal cones. One 20 Hz control
step = `N_SUBSTEPS` physics steps.

Solver settings (deviation from SPEC §9, see docs/ENVS.md "No LAPACK"): the vmapped-MJX
deadlock of SPEC §9 is two of JAX's batched LAPACK Cholesky kernels (`jax::ParallelBatchMap`)
waiting on each other; with implicitfast + Newton + dense M it hit this env at 128 envs too. So
the model uses no LAPACK at all: `jacobian="sparse"` (MJX's own sparse L'DL factorization),
`integrator="Euler"` with the servo damping moved from the actuators (kv = 0) into the joints
(`damping="40"`, which Euler's default `eulerdamp` integrates implicitly, i.e. the same
velocity-implicit treatment implicitfast gives actuator kv). The constraint solver is Newton (at
most 30 iterations / 10 line-search iterations) with its nv x nv Cholesky unrolled in plain jnp
instead of LAPACK (`envs.solver.step`, which every MJX step of the scenes goes through): 2.4x the
control steps/s of the CG solver it replaced on the goal scene at batch 128 (CG needed all 30
iterations; with 5 it let grasped blocks slip), docs/ENVS.md "No LAPACK".

Frames: the table top is the plane z = 0, the robot base stands at (0, -0.42, 0) and faces +y.

Contact pruning (SPEC §9) by bitmask (MuJoCo collides A, B iff A.type & B.aff or B.type & A.aff):

    class        contype conaffinity   collides with
    static       1       0             objects            (table plane, plate, basket walls)
    object       2       1|2|4         static, objects, finger pads
    finger pad   4       8             objects, articulated parts
    articulated  8       0             finger pads        (drawer handle, button cap)
    everything else (arm links, cabinet carcass, decorations): contype = conaffinity = 0.

On top of that MJX's broad phase keeps only the `MAX_GEOM_PAIRS` nearest box-box pairs per step
(custom numeric `max_geom_pairs`), which bounds the contact slots (see `docs/ENVS.md`).

Geom groups (for the renderer's `geomgroup` mask): 0 scene, 1 arm + fingers, 2 palm (hidden from
the wrist camera, which sits in it), 3 collision-only hulls (never drawn).
"""

from __future__ import annotations

import dataclasses
import functools

import mujoco
import numpy as np

# Physics (SPEC §9).
TIMESTEP = 0.005
N_SUBSTEPS = 10  # 10 x 5 ms = one 20 Hz control step
MAX_GEOM_PAIRS = 8

ROBOT_BASE = (0.0, -0.42, 0.0)
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
FINGER_JOINTS = ("finger_r", "finger_l")
FINGER_OPEN = 0.045  # finger joint at "open" (inner pad gap = 2 q = 9 cm)
FINGER_CLOSED_CMD = -0.02  # servo target when closing: below the joint limit so the force saturates
FINGER_FORCE = 20.0
TOOL_TIP = 0.014  # the pads reach this far beyond the tool site along the tool axis
PAD_HALF = (0.006, 0.012, 0.022)

# Objects (free bodies): name -> (half sizes of the collision box, mass, rgba).
BLOCK_HALF = 0.02
BOWL_HALF = (0.03, 0.03, 0.02)
OBJECTS = ("red_block", "green_block", "bowl")

# Fixtures (fixed layout; objects are randomized per task, see envs/tasks.py).
PLATE_POS = (0.02, 0.16)
PLATE_HALF = (0.06, 0.06, 0.005)
BASKET_POS = (-0.22, -0.04)
BASKET_INNER = 0.06  # inner half width
BASKET_WALL = (0.006, 0.05)  # half thickness, height
CABINET_POS = (0.28, 0.25)
CABINET_HALF = (0.11, 0.10, 0.09)  # carcass half sizes; top at z = 0.18
DRAWER_RANGE = 0.16  # slide joint range [0, 0.16] m, positive = open (towards the robot)
HANDLE_STANDOFF = 0.05  # handle bar to drawer front, along -y
HANDLE_Z = 0.09
HANDLE_RADIUS = 0.008
BUTTON_POS = (-0.22, 0.22)
BUTTON_BASE_HALF = (0.04, 0.04, 0.02)
BUTTON_CAP_HALF = (0.022, 0.022, 0.01)
BUTTON_TRAVEL = 0.015  # slide range [-0.015, 0]
ZONE_POS = (0.30, -0.08)  # push target zone (a painted square, no collision)
ZONE_HALF = 0.05


@dataclasses.dataclass(frozen=True)
class ObjectDef:
    """A free object of the clutter scene: collision-box half sizes, colour, mass (kg), whether it
    is drawn as an open bowl, and its parking spot (x, y) in the off-stage row."""

    half: tuple[float, float, float]
    rgba: tuple[float, float, float, float]
    mass: float
    park: tuple[float, float]
    bowl: bool = False


# Scenes (SCENES[name] = the suites built on it). The goal scene is frozen; the spatial, object
# and long suites share the clutter scene, so one compiled rollout serves all 30 of their tasks.
SCENES = ("goal", "clutter")
# Parking row of the clutter scene: y = PARK_Y is behind the fixtures, outside the agentview
# frustum (its lower edge meets the table at y ~ 0.32) and beyond every expert path, so objects
# a task does not use rest there untouched.
PARK_Y = 0.40
_BLACK = (0.08, 0.08, 0.09, 1)
_park = lambda k: (round(-0.44 + 0.08 * k, 4), PARK_Y)
CLUTTER_OBJECTS: dict[str, ObjectDef] = {
    "red_block": ObjectDef((0.02, 0.02, 0.02), (0.85, 0.1, 0.1, 1), 0.05, _park(0)),
    "green_block": ObjectDef((0.02, 0.02, 0.02), (0.1, 0.7, 0.15, 1), 0.05, _park(1)),
    "bowl": ObjectDef((0.03, 0.03, 0.02), (0.2, 0.4, 0.9, 1), 0.1, _park(2), bowl=True),
    "yellow_box": ObjectDef((0.025, 0.035, 0.015), (0.95, 0.85, 0.1, 1), 0.06, _park(3)),
    "white_carton": ObjectDef((0.02, 0.02, 0.04), (0.95, 0.95, 0.95, 1), 0.08, _park(4)),
    "orange_box": ObjectDef((0.025, 0.018, 0.03), (0.95, 0.5, 0.1, 1), 0.07, _park(5)),
    "purple_cube": ObjectDef((0.015, 0.015, 0.015), (0.5, 0.15, 0.7, 1), 0.03, _park(6)),
    "cyan_bar": ObjectDef((0.015, 0.045, 0.015), (0.1, 0.8, 0.85, 1), 0.05, _park(7)),
    "brown_box": ObjectDef((0.03, 0.03, 0.025), (0.45, 0.28, 0.12, 1), 0.1, _park(8)),
    "pink_block": ObjectDef((0.02, 0.02, 0.02), (0.95, 0.45, 0.65, 1), 0.05, _park(9)),
    "black_bowl_a": ObjectDef((0.03, 0.03, 0.02), _BLACK, 0.1, _park(10), bowl=True),
    "black_bowl_b": ObjectDef((0.03, 0.03, 0.02), _BLACK, 0.1, _park(11), bowl=True),
}
DRAWER_INSIDE = 0.06  # drawer_inside site: this far behind the drawer front's inner face

_STATIC = 'contype="1" conaffinity="0"'
_OBJECT = 'contype="2" conaffinity="7"'
_PAD = 'contype="4" conaffinity="8"'
_ARTIC = 'contype="8" conaffinity="0"'
_NOCOL = 'contype="0" conaffinity="0"'


def _look_at(pos, target):
    """xyaxes of a MuJoCo camera at `pos` looking at `target` (camera looks along its -z, y up)."""
    pos, target = np.asarray(pos, float), np.asarray(target, float)
    f = target - pos
    f /= np.linalg.norm(f)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    return " ".join(f"{v:.6f}" for v in (*right, *up))


def _fmt(*v):
    return " ".join(f"{x:g}" for x in v)


def _box(name, pos, half, rgba, cls, group=0, extra=""):
    return (
        f'<geom name="{name}" type="box" pos="{_fmt(*pos)}" size="{_fmt(*half)}" '
        f'rgba="{_fmt(*rgba)}" {cls} group="{group}" {extra}/>'
    )


def _free_object(name, pos, half, rgba, mass, bowl=False):
    """XML of one free object body: a collision box (or, `bowl=True`, an open box drawn from thin
    walls that collides as one box hull in geom group 3, like the goal scene's bowl) + a centre site."""
    x, y = pos
    inner = (
        ""
        if not bowl
        else "".join(
            _box(f"{name}_{g}", p, h, rgba, _NOCOL, extra='mass="0"')
            for g, p, h in (
                ("bottom", (0, 0, -half[2] + 0.003), (half[0] - 0.002, half[1] - 0.002, 0.003)),
                ("wall0", (half[0] - 0.003, 0, 0), (0.003, half[1], half[2])),
                ("wall1", (-half[0] + 0.003, 0, 0), (0.003, half[1], half[2])),
                ("wall2", (0, half[1] - 0.003, 0), (half[0] - 0.006, 0.003, half[2])),
                ("wall3", (0, -half[1] + 0.003, 0), (half[0] - 0.006, 0.003, half[2])),
            )
        )
    )
    return f"""
    <body name="{name}" pos="{_fmt(x, y, half[2] + 0.001)}">
      <freejoint name="{name}_jnt"/>
      {
        _box(
            name,
            (0, 0, 0),
            half,
            rgba,
            _OBJECT,
            group=3 if bowl else 0,
            extra=f'mass="{mass:g}" friction="1.5 0.005 0.0001"',
        )
    }{inner}
      <site name="{name}" size="0.005" rgba="0 0 0 0"/>
    </body>"""


def build_mjcf(name: str = "goal") -> str:
    """Returns the MJCF text of scene `name` (SCENES; module docstring for conventions).

    "goal" is the goal suite's scene (kept byte-identical: datasets and tests depend on it);
    "clutter" (spatial, object and long suites) has the same robot, fixtures and physics, no push
    zone, a drawer bottom that objects rest on (static contact class) with a `drawer_inside` site,
    and the twelve free objects of CLUTTER_OBJECTS."""
    if name not in SCENES:
        raise ValueError(f"unknown scene {name!r}; valid scenes: {', '.join(SCENES)}")
    goal = name == "goal"
    bx, by = BASKET_POS
    bi, (bt, bh) = BASKET_INNER, BASKET_WALL
    walls = []
    for i, (dx, dy, hx, hy) in enumerate(
        [
            (bi + bt, 0, bt, bi + 2 * bt),
            (-bi - bt, 0, bt, bi + 2 * bt),
            (0, bi + bt, bi, bt),
            (0, -bi - bt, bi, bt),
        ]
    ):
        walls.append(
            _box(
                f"basket_wall{i}",
                (bx + dx, by + dy, bh / 2),
                (hx, hy, bh / 2),
                (0.55, 0.35, 0.2, 1),
                _STATIC,
                extra='material="wood"',
            )
        )
    cx, cy = CABINET_POS
    chx, chy, chz = CABINET_HALF
    px, py = BUTTON_POS
    drawer_len = 2 * chy - 0.02
    front_y = -chy  # drawer front face (closed), in cabinet coordinates
    pad_x, pad_y, pad_z = PAD_HALF
    agent_pos = (0.0, 0.62, 0.62)
    agent_xy = _look_at(agent_pos, (0.0, -0.06, 0.0))
    objects_xml = f"""
    <body name="red_block" pos="0 -0.13 {BLOCK_HALF + 0.001}">
      <freejoint name="red_block_jnt"/>
      {
        _box(
            "red_block",
            (0, 0, 0),
            (BLOCK_HALF,) * 3,
            (0.85, 0.1, 0.1, 1),
            _OBJECT,
            extra='mass="0.05" friction="1.5 0.005 0.0001"',
        )
    }
      <site name="red_block" size="0.005" rgba="0 0 0 0"/>
    </body>
    <body name="green_block" pos="0.13 -0.08 {BLOCK_HALF + 0.001}">
      <freejoint name="green_block_jnt"/>
      {
        _box(
            "green_block",
            (0, 0, 0),
            (BLOCK_HALF,) * 3,
            (0.1, 0.7, 0.15, 1),
            _OBJECT,
            extra='mass="0.05" friction="1.5 0.005 0.0001"',
        )
    }
      <site name="green_block" size="0.005" rgba="0 0 0 0"/>
    </body>
    <body name="bowl" pos="-0.04 0.05 {BOWL_HALF[2] + 0.001}">
      <freejoint name="bowl_jnt"/>
      {
        _box(
            "bowl",
            (0, 0, 0),
            BOWL_HALF,
            (0.2, 0.4, 0.9, 1),
            _OBJECT,
            group=3,
            extra='mass="0.1" friction="1.5 0.005 0.0001"',
        )
    }
      {
        _box(
            "bowl_bottom",
            (0, 0, -0.017),
            (0.028, 0.028, 0.003),
            (0.2, 0.4, 0.9, 1),
            _NOCOL,
            extra='mass="0"',
        )
    }
      {
        _box(
            "bowl_wall0",
            (0.027, 0, 0.0),
            (0.003, 0.03, 0.02),
            (0.2, 0.4, 0.9, 1),
            _NOCOL,
            extra='mass="0"',
        )
    }
      {
        _box(
            "bowl_wall1",
            (-0.027, 0, 0.0),
            (0.003, 0.03, 0.02),
            (0.2, 0.4, 0.9, 1),
            _NOCOL,
            extra='mass="0"',
        )
    }
      {
        _box(
            "bowl_wall2",
            (0, 0.027, 0.0),
            (0.024, 0.003, 0.02),
            (0.2, 0.4, 0.9, 1),
            _NOCOL,
            extra='mass="0"',
        )
    }
      {
        _box(
            "bowl_wall3",
            (0, -0.027, 0.0),
            (0.024, 0.003, 0.02),
            (0.2, 0.4, 0.9, 1),
            _NOCOL,
            extra='mass="0"',
        )
    }
      <site name="bowl" size="0.005" rgba="0 0 0 0"/>
    </body>"""
    if not goal:
        objects_xml = "".join(
            _free_object(n, o.park, o.half, o.rgba, o.mass, o.bowl)
            for n, o in CLUTTER_OBJECTS.items()
        )
    zone_xml = (
        f"""
    {_box("zone", (*ZONE_POS, 0.0005), (ZONE_HALF, ZONE_HALF, 0.0005), (0.95, 0.85, 0.1, 1), _NOCOL)}
    <site name="zone" pos="{_fmt(*ZONE_POS, 0)}" size="0.005" rgba="0 0 0 0"/>"""
        if goal
        else ""
    )
    drawer_bottom_cls = _NOCOL if goal else _STATIC
    drawer_site = (
        ""
        if goal
        else (
            f'\n        <site name="drawer_inside" pos="0 {_fmt(front_y + 0.016 + DRAWER_INSIDE)} 0.035" '
            'size="0.005" rgba="0 0 0 0"/>'
        )
    )
    return f"""<mujoco model="leevla_{name}_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{
        TIMESTEP
    }" integrator="Euler" solver="Newton" jacobian="sparse" iterations="30" ls_iterations="10"
          cone="pyramidal" gravity="0 0 -9.81"/>
  <custom><numeric name="max_geom_pairs" data="{MAX_GEOM_PAIRS}"/></custom>
  <visual><global offwidth="640" offheight="480"/></visual>
  <asset>
    <material name="wood" rgba="0.55 0.35 0.2 1" specular="0.1"/>
    <material name="metal" rgba="0.6 0.62 0.66 1" specular="0.5"/>
    <material name="table" rgba="0.75 0.72 0.66 1"/>
  </asset>
  <default>
    <joint armature="0.1" damping="1"/>
    <geom condim="3" solref="0.01 1" solimp="0.9 0.95 0.001"/>
    <position ctrllimited="true"/>
  </default>
  <worldbody>
    <light name="sun" pos="0 0 2" dir="0 0 -1" directional="true"/>
    <geom name="table" type="plane" size="0.5 0.45 0.02" pos="0 0 0" material="table" {_STATIC}
          friction="1 0.005 0.0001" group="0"/>
    <geom name="table_body" type="box" size="0.5 0.45 0.02" pos="0 0 -0.0201" rgba="0.55 0.5 0.45 1"
          {_NOCOL} group="0"/>
    <site name="world" pos="0 0 0" size="0.005" rgba="0 0 0 0"/>
    <camera name="agentview" pos="{_fmt(*agent_pos)}" xyaxes="{agent_xy}" fovy="45"/>

    <!-- fixtures -->
    {
        _box(
            "plate",
            (*PLATE_POS, PLATE_HALF[2]),
            PLATE_HALF,
            (0.95, 0.95, 0.92, 1),
            _STATIC,
            extra='friction="1.5 0.005 0.0001"',
        )
    }
    <site name="plate" pos="{_fmt(*PLATE_POS, 2 * PLATE_HALF[2])}" size="0.005" rgba="0 0 0 0"/>
    {"".join(walls)}
    <site name="basket" pos="{_fmt(bx, by, 0)}" size="0.005" rgba="0 0 0 0"/>{zone_xml}

    <body name="cabinet" pos="{_fmt(cx, cy, 0)}">
      {
        _box(
            "cab_top",
            (0, 0, 2 * chz - 0.01),
            (chx, chy, 0.01),
            (0.5, 0.32, 0.18, 1),
            _NOCOL,
            extra='material="wood"',
        )
    }
      {
        _box(
            "cab_bottom",
            (0, 0, 0.005),
            (chx, chy, 0.005),
            (0.5, 0.32, 0.18, 1),
            _NOCOL,
            extra='material="wood"',
        )
    }
      {
        _box(
            "cab_left",
            (-chx + 0.01, 0, chz),
            (0.01, chy, chz),
            (0.5, 0.32, 0.18, 1),
            _NOCOL,
            extra='material="wood"',
        )
    }
      {
        _box(
            "cab_right",
            (chx - 0.01, 0, chz),
            (0.01, chy, chz),
            (0.5, 0.32, 0.18, 1),
            _NOCOL,
            extra='material="wood"',
        )
    }
      {
        _box(
            "cab_back",
            (0, chy - 0.01, chz),
            (chx, 0.01, chz),
            (0.5, 0.32, 0.18, 1),
            _NOCOL,
            extra='material="wood"',
        )
    }
      <site name="cabinet" pos="0 {_fmt(front_y)} 0" size="0.005" rgba="0 0 0 0"/>
      <body name="drawer" pos="0 0 0">
        <joint name="drawer" type="slide" axis="0 -1 0" range="0 {
        DRAWER_RANGE
    }" damping="8" armature="0.2"/>
        {
        _box(
            "drawer_front",
            (0, front_y + 0.008, chz),
            (chx - 0.025, 0.008, chz - 0.03),
            (0.62, 0.42, 0.25, 1),
            _NOCOL,
            extra='mass="0.3"',
        )
    }
        {
        _box(
            "drawer_bottom",
            (0, front_y + drawer_len / 2, 0.03),
            (chx - 0.03, drawer_len / 2, 0.005),
            (0.45, 0.3, 0.16, 1),
            drawer_bottom_cls,
            extra='mass="0.2"',
        )
    }{drawer_site}
        <geom name="handle_post0" type="capsule" fromto="-0.04 {_fmt(front_y)} {HANDLE_Z} -0.04 {
        _fmt(front_y - HANDLE_STANDOFF)
    } {HANDLE_Z}"
              size="0.005" material="metal" {_NOCOL} mass="0.01"/>
        <geom name="handle_post1" type="capsule" fromto="0.04 {_fmt(front_y)} {HANDLE_Z} 0.04 {
        _fmt(front_y - HANDLE_STANDOFF)
    } {HANDLE_Z}"
              size="0.005" material="metal" {_NOCOL} mass="0.01"/>
        <geom name="handle" type="capsule" fromto="-0.05 {_fmt(front_y - HANDLE_STANDOFF)} {
        HANDLE_Z
    } 0.05 {_fmt(front_y - HANDLE_STANDOFF)} {HANDLE_Z}"
              size="{HANDLE_RADIUS}" material="metal" {
        _ARTIC
    } mass="0.05" friction="1 0.005 0.0001"/>
        <site name="handle" pos="0 {_fmt(front_y - HANDLE_STANDOFF)} {
        HANDLE_Z
    }" size="0.005" rgba="0 0 0 0"/>
      </body>
    </body>

    <body name="button_base" pos="{_fmt(px, py, 0)}">
      {
        _box(
            "button_base",
            (0, 0, BUTTON_BASE_HALF[2]),
            BUTTON_BASE_HALF,
            (0.3, 0.3, 0.32, 1),
            _NOCOL,
            extra='material="metal"',
        )
    }
      <body name="button" pos="0 0 {2 * BUTTON_BASE_HALF[2] + BUTTON_CAP_HALF[2]}">
        <joint name="button" type="slide" axis="0 0 1" range="{-BUTTON_TRAVEL} 0" stiffness="300"
               springref="0" damping="3" armature="0.05"/>
        {
        _box("button", (0, 0, 0), BUTTON_CAP_HALF, (0.9, 0.1, 0.6, 1), _ARTIC, extra='mass="0.02"')
    }
        <site name="button" pos="0 0 {BUTTON_CAP_HALF[2]}" size="0.005" rgba="0 0 0 0"/>
      </body>
    </body>
    {objects_xml}

    <!-- robot -->
    <body name="base" pos="{_fmt(*ROBOT_BASE)}">
      <geom name="pedestal" type="capsule" fromto="0 0 0 0 0 0.05" size="0.06" rgba="0.2 0.2 0.22 1"
            {_NOCOL} group="1"/>
      <body name="shoulder" pos="0 0 0.09" gravcomp="1">
        <joint name="shoulder_pan" axis="0 0 1" range="-3.14 3.14" damping="40"/>
        <geom type="capsule" fromto="0 0 -0.04 0 0 0.02" size="0.045" rgba="0.3 0.45 0.7 1" {
        _NOCOL
    } group="1"/>
        <body name="upper_arm" pos="0 0 0" gravcomp="1">
          <joint name="shoulder_lift" axis="1 0 0" range="-3.14 3.14" damping="40"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.40" size="0.04" rgba="0.75 0.75 0.78 1" {
        _NOCOL
    } group="1"/>
          <body name="forearm" pos="0 0 0.40" gravcomp="1">
            <joint name="elbow" axis="1 0 0" range="-3.14 3.14" damping="40"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.36" size="0.032" rgba="0.75 0.75 0.78 1" {
        _NOCOL
    } group="1"/>
            <body name="wrist1" pos="0 0 0.36" gravcomp="1">
              <joint name="wrist_1" axis="1 0 0" range="-3.14 3.14" damping="40"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.07" size="0.03" rgba="0.3 0.45 0.7 1" {
        _NOCOL
    } group="1"/>
              <body name="wrist2" pos="0 0 0.07" gravcomp="1">
                <joint name="wrist_2" axis="0 1 0" range="-3.14 3.14" damping="40"/>
                <geom type="capsule" fromto="0 0 0 0 0 0.05" size="0.028" rgba="0.3 0.45 0.7 1" {
        _NOCOL
    } group="1"/>
                <body name="hand" pos="0 0 0.06" gravcomp="1">
                  <joint name="wrist_3" axis="0 0 1" range="-3.14 3.14" damping="40"/>
                  <geom name="palm" type="box" pos="0 0 0.015" size="0.055 0.02 0.015" rgba="0.15 0.15 0.17 1"
                        {_NOCOL} group="2" mass="0.3"/>
                  <camera name="eye_in_hand" pos="0 -0.03 0.03" xyaxes="1 0 0 0 -1 0" fovy="75"/>
                  <site name="tool" pos="0 0 {
        0.03 + 2 * pad_z - TOOL_TIP
    }" size="0.006" rgba="1 0 0 0"/>
                  <body name="finger_r" pos="0 0 0.03" gravcomp="1">
                    <joint name="finger_r" type="slide" axis="1 0 0" range="0 {
        FINGER_OPEN
    }" armature="0.02" damping="12"/>
                    <geom name="pad_r" type="box" pos="{pad_x} 0 {pad_z}" size="{
        _fmt(*PAD_HALF)
    }" rgba="0.25 0.25 0.28 1"
                          {
        _PAD
    } group="1" mass="0.05" friction="1.5 0.005 0.0001" solimp="0.95 0.99 0.001" solref="0.005 1"/>
                  </body>
                  <body name="finger_l" pos="0 0 0.03" gravcomp="1">
                    <joint name="finger_l" type="slide" axis="-1 0 0" range="0 {
        FINGER_OPEN
    }" armature="0.02" damping="12"/>
                    <geom name="pad_l" type="box" pos="{-pad_x} 0 {pad_z}" size="{
        _fmt(*PAD_HALF)
    }" rgba="0.25 0.25 0.28 1"
                          {
        _PAD
    } group="1" mass="0.05" friction="1.5 0.005 0.0001" solimp="0.95 0.99 0.001" solref="0.005 1"/>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <joint joint1="finger_l" joint2="finger_r" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>
  <actuator>
    <position name="shoulder_pan" joint="shoulder_pan" kp="400" ctrlrange="-6.3 6.3"/>
    <position name="shoulder_lift" joint="shoulder_lift" kp="400" ctrlrange="-6.3 6.3"/>
    <position name="elbow" joint="elbow" kp="400" ctrlrange="-6.3 6.3"/>
    <position name="wrist_1" joint="wrist_1" kp="400" ctrlrange="-6.3 6.3"/>
    <position name="wrist_2" joint="wrist_2" kp="400" ctrlrange="-6.3 6.3"/>
    <position name="wrist_3" joint="wrist_3" kp="400" ctrlrange="-6.3 6.3"/>
    <position name="gripper" joint="finger_r" kp="500" ctrlrange="{FINGER_CLOSED_CMD} {FINGER_OPEN}"
              forcelimited="true" forcerange="{-FINGER_FORCE} {FINGER_FORCE}"/>
  </actuator>
</mujoco>
"""


@functools.lru_cache(maxsize=None)
def load_model(name: str = "goal") -> mujoco.MjModel:
    """The native model of scene `name` (cached; treat as read-only). The home pose is set by
    callers (`robot.home_qpos()`)."""
    return mujoco.MjModel.from_xml_string(build_mjcf(name))


@functools.lru_cache(maxsize=None)
def load_mjx_model(name: str = "goal"):
    """`mjx.put_model(load_model(name))`, cached: every env of a scene shares one device model."""
    from mujoco import mjx

    return mjx.put_model(load_model(name))


@functools.lru_cache(maxsize=None)
def make_mjx_data(name: str = "goal"):
    """A template `mjx.make_data` of scene `name` (cached; JAX arrays are immutable)."""
    from mujoco import mjx

    return mjx.make_data(load_mjx_model(name))


def name2id(m: mujoco.MjModel, objtype: str, name: str) -> int:
    """MuJoCo id of a named element; raises KeyError naming the element if it does not exist."""
    i = mujoco.mj_name2id(m, getattr(mujoco.mjtObj, f"mjOBJ_{objtype.upper()}"), name)
    if i < 0:
        raise KeyError(f"no {objtype} named {name!r} in the scene")
    return i
