"""Tasks as data: instruction + initial-state ranges + success conditions + expert skills (SPEC §4).

A `TaskSpec` is everything that distinguishes one task from another in its scene:
  - `instruction`: the language goal;
  - `init`: uniform ranges for the object positions (x, y[, dz]; objects rest on the table or
    dz above it) and for articulated joints (drawer, button), applied on top of the scene's
    defaults (`SCENE_INIT`);
  - `success`: a tuple of `Condition`s that must all hold (jittable functions of mjx.Data);
  - `expert`: the waypoint list from `envs.skills` primitives;
  - `max_steps`: evaluation horizon = longest expert episode over the benchmark's initial
    states plus a margin (goal: `bench/envs.py`; spatial / object / long: `bench/experts.py`
    and `EXPERT_LONGEST`; see docs/ENVS.md);
  - `scene`: the scene the task runs in ("goal" or "clutter").

Object yaw is not randomized (blocks and bowl stay axis-aligned; the fixed-yaw expert grasps
across x); fixtures (plate, basket, cabinet, button, push zone) have a fixed layout, as the
scene of LIBERO-Goal does.

Scenes (`TaskSpec.scene`, envs/scene.py SCENES): the `goal` suite runs in the frozen goal scene;
`spatial`, `object` and `long` share the clutter scene (twelve objects; the ones a task does not
use rest in the off-stage parking row). Each scene has its own sampled quantities
(`SCENE_INIT[scene]`: object x, y (and, in the clutter scene, a lift dz above the table, for
objects that start on the plate), then the drawer and button joints) in a fixed order.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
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
OBJECT_REST_Z = {
    "red_block": scene.BLOCK_HALF,
    "green_block": scene.BLOCK_HALF,
    "bowl": scene.BOWL_HALF[2],
}
# The clutter scene: every object parked (zero-width ranges) unless a task moves it on stage;
# objects sample (x, y, dz), dz = height of the support under the object (0 = table).
CLUTTER_INIT: Mapping[str, tuple] = {
    **{
        n: ((o.park[0],) * 2, (o.park[1],) * 2, (0.0, 0.0))
        for n, o in scene.CLUTTER_OBJECTS.items()
    },
    "drawer": (0.0, 0.01),
    "button": (0.0, 0.0),
}
SCENE_INIT: dict[str, Mapping[str, tuple]] = {"goal": DEFAULT_INIT, "clutter": CLUTTER_INIT}
SCENE_REST_Z: dict[str, Mapping[str, float]] = {
    "goal": OBJECT_REST_Z,
    "clutter": {n: o.half[2] for n, o in scene.CLUTTER_OBJECTS.items()},
}


def init_layout(scene_name: str) -> list[tuple[str, int]]:
    """[(name, number of sampled values)] of a scene, in the order of TaskParams.init_lo/hi.
    Objects: 2 (x, y) or 3 (x, y, dz); joints: 1."""
    out = []
    for n, r in SCENE_INIT[scene_name].items():
        r = np.asarray(r)
        out.append((n, 1 if r.ndim == 1 else r.shape[0]))
    return out


@dataclasses.dataclass(frozen=True)
class Condition:
    """One jittable success condition. kinds:
    "in_box":  site `a` centre within +-half[0:2] of site `b` (xy) and b.z + z_lo <= a.z <= b.z + z_hi
    "joint_lt" / "joint_gt": joint `a` position < / > value
    """

    kind: (
        str  # also "not_in_box": the negation of "in_box" (e.g. a distractor stays off the target)
    )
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
    scene: str = "goal"

    def init_ranges(self) -> dict:
        if self.scene not in SCENE_INIT:
            raise ValueError(
                f"task {self.name!r}: unknown scene {self.scene!r}; valid: {sorted(SCENE_INIT)}"
            )
        return {**SCENE_INIT[self.scene], **self.init}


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
        "open_the_drawer",
        "open the drawer of the cabinet",
        tuple(skills.pull("handle", "cabinet", _DRAWER_OPEN_TO)),
        (Condition("joint_gt", "drawer", value=0.12),),
        max_steps=120,
    ),
    TaskSpec(
        "close_the_drawer",
        "close the drawer of the cabinet",
        tuple(skills.push_handle("handle", "cabinet", _DRAWER_CLOSE_TO)),
        (Condition("joint_lt", "drawer", value=0.01),),
        init={"drawer": (0.12, 0.15)},
        max_steps=120,
    ),
    TaskSpec(
        "press_the_button",
        "press the button",
        tuple(skills.press("button", depth=0.02)),
        (Condition("joint_lt", "button", value=-0.01),),
        max_steps=100,
    ),
    TaskSpec(
        "put_the_red_block_on_the_plate",
        "put the red block on the plate",
        tuple(skills.pick_and_place("red_block", "plate", _B + 0.006)),
        (on_top("red_block", "plate", _PLATE_XY, _B),),
        max_steps=220,
    ),
    TaskSpec(
        "put_the_bowl_on_the_plate",
        "put the bowl on the plate",
        tuple(skills.pick_and_place("bowl", "plate", _BZ + 0.006)),
        (on_top("bowl", "plate", _PLATE_XY, _BZ),),
        max_steps=220,
    ),
    TaskSpec(
        "put_the_green_block_in_the_basket",
        "put the green block in the basket",
        tuple(skills.pick_and_place("green_block", "basket", _B + 0.01)),
        (_in_basket("green_block", _B),),
        max_steps=220,
    ),
    TaskSpec(
        "put_the_red_block_in_the_basket",
        "put the red block in the basket",
        tuple(skills.pick_and_place("red_block", "basket", _B + 0.01)),
        (_in_basket("red_block", _B),),
        max_steps=220,
    ),
    TaskSpec(
        "put_the_bowl_in_the_basket",
        "put the bowl in the basket",
        tuple(skills.pick_and_place("bowl", "basket", _BZ + 0.01)),
        (_in_basket("bowl", _BZ),),
        max_steps=220,
    ),
    TaskSpec(
        "stack_the_red_block_on_the_green_block",
        "stack the red block on the green block",
        tuple(skills.pick_and_place("red_block", "green_block", 2 * _B + 0.006)),
        (
            Condition(
                "in_box", "red_block", "green_block", (0.015, 0.015), 2 * _B - 0.008, 2 * _B + 0.008
            ),
        ),
        max_steps=220,
    ),
    TaskSpec(
        "push_the_green_block_to_the_yellow_zone",
        "push the green block to the yellow zone",
        tuple(skills.push("green_block", "zone")),
        (
            Condition(
                "in_box",
                "green_block",
                "zone",
                (scene.ZONE_HALF - 0.01, scene.ZONE_HALF - 0.01),
                _B - 0.01,
                _B + 0.01,
            ),
        ),
        max_steps=160,
    ),
)

# ---------------------------------------------------------------------------------------------
# The clutter scene's suites (spatial, object, long; SPEC §4). Place heights: the tool (at the
# grasped object's centre) stops `half_z + gap` above the target site, then the gripper opens.
_OBJ = scene.CLUTTER_OBJECTS
_hz = lambda o: _OBJ[o].half[2]
_DRAWER_XY = (0.05, 0.04)  # drawer_inside: the exposed floor of the open drawer, shrunk


def _on_plate(obj: str) -> Condition:
    return on_top(obj, "plate", _PLATE_XY, _hz(obj))


def _in_basket_c(obj: str) -> Condition:
    return _in_basket(obj, _hz(obj))


def _in_drawer(obj: str) -> Condition:
    return Condition("in_box", obj, "drawer_inside", _DRAWER_XY, _hz(obj) - 0.012, _hz(obj) + 0.012)


def _off(obj: str, target: str, half_xy) -> Condition:
    """`obj`'s centre is not over the target's footprint, at any height (the distractor stays off)."""
    return Condition("not_in_box", obj, target, tuple(half_xy), -1.0, 1.0)


def _pp_plate(obj, **kw):
    return skills.pick_and_place(obj, "plate", _hz(obj) + 0.006, **kw)


def _pp_basket(obj, **kw):
    return skills.pick_and_place(obj, "basket", _hz(obj) + 0.01, **kw)


def _pp_drawer(obj):
    return skills.pick_and_place(obj, "drawer_inside", _hz(obj) + 0.01)


def _xy(x, y, dz=(0.0, 0.0)):
    return (tuple(x), tuple(y), tuple(dz))


_A, _B2 = "black_bowl_a", "black_bowl_b"  # the target bowl and its identical distractor
_PLATE_OFF = (scene.PLATE_HALF[0] + 0.01, scene.PLATE_HALF[1] + 0.01)
_BASKET_OFF = (scene.BASKET_INNER + 0.01, scene.BASKET_INNER + 0.01)


# Longest expert episode (steps until the predicate first held) per task over the benchmark's
# initial states (bench/experts.py, docs/ENVS.md); max_steps = 2.5 x that, rounded up to 10
# steps (the goal suite's margin: room for a learned policy's slower, corrective behaviour).
# Measured in session 4 with the 16 / 10-step grip holds; the session-16 experts (3 steps) are
# shorter, and the table stays as measured: it fixes the suites' horizons, which do not change.
EXPERT_LONGEST: dict[str, int] = {
    "pick_up_the_black_bowl_on_the_robots_left_and_place_it_on_the_plate": 79,
    "pick_up_the_black_bowl_on_the_robots_right_and_place_it_on_the_plate": 84,
    "pick_up_the_black_bowl_closest_to_the_robot_and_place_it_on_the_plate": 85,
    "pick_up_the_black_bowl_farthest_from_the_robot_and_place_it_on_the_plate": 76,
    "pick_up_the_black_bowl_in_front_of_the_cabinet_and_place_it_on_the_plate": 92,
    "pick_up_the_black_bowl_next_to_the_basket_and_place_it_on_the_plate": 79,
    "pick_up_the_black_bowl_between_the_red_block_and_the_green_block_and_place_it_on_the_plate": 77,
    "pick_up_the_black_bowl_next_to_the_button_and_place_it_on_the_plate": 82,
    "pick_up_the_black_bowl_on_the_plate_and_place_it_in_the_basket": 92,
    "pick_up_the_black_bowl_next_to_the_plate_and_place_it_on_the_plate": 79,
    "pick_up_the_red_block_and_place_it_in_the_basket": 77,
    "pick_up_the_green_block_and_place_it_in_the_basket": 82,
    "pick_up_the_blue_bowl_and_place_it_in_the_basket": 95,
    "pick_up_the_flat_yellow_box_and_place_it_in_the_basket": 107,
    "pick_up_the_tall_white_carton_and_place_it_in_the_basket": 77,
    "pick_up_the_orange_box_and_place_it_in_the_basket": 83,
    "pick_up_the_small_purple_cube_and_place_it_in_the_basket": 93,
    "pick_up_the_long_cyan_bar_and_place_it_in_the_basket": 108,
    "pick_up_the_big_brown_box_and_place_it_in_the_basket": 74,
    "pick_up_the_pink_block_and_place_it_in_the_basket": 86,
    "open_the_drawer_and_put_the_red_block_inside": 149,
    "put_the_bowl_on_the_plate_and_press_the_button": 115,
    "put_both_the_red_block_and_the_green_block_in_the_basket": 219,
    "put_the_red_block_on_the_plate_and_the_green_block_in_the_basket": 214,
    "open_the_drawer_and_press_the_button": 91,
    "put_the_red_block_in_the_basket_and_press_the_button": 120,
    "put_the_green_block_in_the_drawer_and_close_it": 131,
    "put_the_bowl_on_the_plate_and_the_red_block_in_the_basket": 180,
    "stack_the_red_block_on_the_green_block_and_put_the_bowl_in_the_basket": 188,
    "close_the_drawer_and_put_the_red_block_on_the_plate": 144,
}


def _horizon(name: str) -> int:
    return int(10 * math.ceil(2.5 * EXPERT_LONGEST[name] / 10))


def _spatial(
    slug: str, relation: str, a_init, b_init, *, target: str = "plate", extra=None
) -> TaskSpec:
    """Pick the black bowl that stands in `relation`, place it on the plate (or in the basket);
    the identical second bowl must not end up there."""
    if target == "plate":
        name = f"pick_up_the_black_bowl_{slug}_and_place_it_on_the_plate"
        instr = f"pick up the black bowl {relation} and place it on the plate"
        expert, cond = _pp_plate(_A), (_on_plate(_A), _off(_B2, "plate", _PLATE_OFF))
    else:
        name = f"pick_up_the_black_bowl_{slug}_and_place_it_in_the_basket"
        instr = f"pick up the black bowl {relation} and place it in the basket"
        expert, cond = _pp_basket(_A), (_in_basket_c(_A), _off(_B2, "basket", _BASKET_OFF))
    return TaskSpec(
        name,
        instr,
        tuple(expert),
        cond,
        {_A: a_init, _B2: b_init, **(extra or {})},
        max_steps=_horizon(name),
        scene="clutter",
    )


_PTOP = (2 * scene.PLATE_HALF[2],) * 2  # dz of an object that starts on the plate
SPATIAL_TASKS: tuple[TaskSpec, ...] = (
    _spatial(
        "on_the_robots_left",
        "on the robot's left",
        _xy((-0.10, -0.06), (-0.10, -0.04)),
        _xy((0.14, 0.18), (-0.10, -0.04)),
    ),
    _spatial(
        "on_the_robots_right",
        "on the robot's right",
        _xy((0.14, 0.18), (-0.10, -0.04)),
        _xy((-0.10, -0.06), (-0.10, -0.04)),
    ),
    _spatial(
        "closest_to_the_robot",
        "closest to the robot",
        _xy((0.0, 0.10), (-0.19, -0.15)),
        _xy((0.0, 0.10), (-0.02, 0.03)),
    ),
    _spatial(
        "farthest_from_the_robot",
        "farthest from the robot",
        _xy((0.0, 0.10), (-0.02, 0.03)),
        _xy((0.0, 0.10), (-0.19, -0.15)),
    ),
    _spatial(
        "in_front_of_the_cabinet",
        "in front of the cabinet",
        _xy((0.25, 0.30), (-0.02, 0.02)),
        _xy((-0.08, -0.03), (-0.17, -0.12)),
    ),
    _spatial(
        "next_to_the_basket",
        "next to the basket",
        _xy((-0.10, -0.08), (-0.07, -0.01)),
        _xy((0.20, 0.26), (-0.16, -0.10)),
    ),
    _spatial(
        "between_the_red_block_and_the_green_block",
        "between the red block and the green block",
        _xy((0.02, 0.06), (-0.10, -0.06)),
        _xy((0.0, 0.08), (0.01, 0.05)),
        extra={
            "red_block": _xy((-0.12, -0.10), (-0.10, -0.06)),
            "green_block": _xy((0.16, 0.18), (-0.10, -0.06)),
        },
    ),
    _spatial(
        "next_to_the_button",
        "next to the button",
        _xy((-0.14, -0.11), (0.17, 0.21)),
        _xy((0.12, 0.18), (-0.16, -0.10)),
    ),
    _spatial(
        "on_the_plate",
        "on the plate",
        _xy((0.0, 0.04), (0.14, 0.18), _PTOP),
        _xy((0.10, 0.16), (-0.12, -0.06)),
        target="basket",
    ),
    _spatial(
        "next_to_the_plate",
        "next to the plate",
        _xy((0.12, 0.14), (0.14, 0.18)),
        _xy((-0.10, -0.05), (-0.16, -0.10)),
    ),
)

# The object suite: every task shows all twelve objects in the 12 slots of a 4 x 3 grid; object j
# stands in slot (j + 4 i) % 12 in task i, so the target (object i) visits a different slot in
# every task and the layout alone does not give it away.
OBJECT_DESCRIPTIONS = {  # target object -> its words in the instruction (shape x colour x size)
    "red_block": "red block",
    "green_block": "green block",
    "bowl": "blue bowl",
    "yellow_box": "flat yellow box",
    "white_carton": "tall white carton",
    "orange_box": "orange box",
    "purple_cube": "small purple cube",
    "cyan_bar": "long cyan bar",
    "brown_box": "big brown box",
    "pink_block": "pink block",
}
SLOT_X = (-0.06, 0.06, 0.18, 0.30)
SLOT_Y = (-0.17, -0.065, 0.04)
SLOT_JITTER = 0.01


def _slot(k: int):
    x, y = SLOT_X[k % 4], SLOT_Y[k // 4]
    return _xy((x - SLOT_JITTER, x + SLOT_JITTER), (y - SLOT_JITTER, y + SLOT_JITTER))


def _object_task(i: int, obj: str) -> TaskSpec:
    words = OBJECT_DESCRIPTIONS[obj]
    layout = {o: _slot((j + 4 * i) % 12) for j, o in enumerate(_OBJ)}
    name = f"pick_up_the_{words.replace(' ', '_')}_and_place_it_in_the_basket"
    return TaskSpec(
        name,
        f"pick up the {words} and place it in the basket",
        tuple(_pp_basket(obj)),
        (_in_basket_c(obj),),
        layout,
        max_steps=_horizon(name),
        scene="clutter",
    )


OBJECT_TASKS: tuple[TaskSpec, ...] = tuple(
    _object_task(i, o) for i, o in enumerate(OBJECT_DESCRIPTIONS)
)

# The long suite: two steps, success when both hold at the same time (a pressed button springs
# back, so "press" is always the second step).
_RED = _xy((-0.04, 0.04), (-0.16, -0.10))
_GREEN = _xy((0.10, 0.16), (-0.10, -0.06))
_BOWL = _xy((-0.08, 0.0), (0.02, 0.07))
_OPEN = (Condition("joint_gt", "drawer", value=0.10),)
_CLOSED = (Condition("joint_lt", "drawer", value=0.01),)
_PRESSED = (Condition("joint_lt", "button", value=-0.01),)
_PULL = skills.pull("handle", "cabinet", _DRAWER_OPEN_TO)
_PUSH = skills.push_handle("handle", "cabinet", _DRAWER_CLOSE_TO)
_PRESS = skills.press("button", depth=0.02)
_DRAWER_IS_OPEN = {"drawer": (0.13, 0.15)}


def _long(name, instr, expert, cond, init) -> TaskSpec:
    return TaskSpec(
        name, instr, tuple(expert), tuple(cond), init, max_steps=_horizon(name), scene="clutter"
    )


LONG_TASKS: tuple[TaskSpec, ...] = (
    _long(
        "open_the_drawer_and_put_the_red_block_inside",
        "open the drawer and put the red block inside",
        [*_PULL, *_pp_drawer("red_block")],
        [*_OPEN, _in_drawer("red_block")],
        {"red_block": _RED},
    ),
    _long(
        "put_the_bowl_on_the_plate_and_press_the_button",
        "put the bowl on the plate and press the button",
        [*_pp_plate("bowl"), *_PRESS],
        [_on_plate("bowl"), *_PRESSED],
        {"bowl": _BOWL},
    ),
    _long(
        "put_both_the_red_block_and_the_green_block_in_the_basket",
        "put both the red block and the green block in the basket",
        [*_pp_basket("red_block", dxy=(0.0, -0.03)), *_pp_basket("green_block", dxy=(0.0, 0.03))],
        [_in_basket_c("red_block"), _in_basket_c("green_block")],
        {"red_block": _RED, "green_block": _GREEN},
    ),
    _long(
        "put_the_red_block_on_the_plate_and_the_green_block_in_the_basket",
        "put the red block on the plate and the green block in the basket",
        [*_pp_plate("red_block"), *_pp_basket("green_block")],
        [_on_plate("red_block"), _in_basket_c("green_block")],
        {"red_block": _RED, "green_block": _GREEN},
    ),
    _long(
        "open_the_drawer_and_press_the_button",
        "open the drawer and press the button",
        [*_PULL, *_PRESS],
        [*_OPEN, *_PRESSED],
        {},
    ),
    _long(
        "put_the_red_block_in_the_basket_and_press_the_button",
        "put the red block in the basket and press the button",
        [*_pp_basket("red_block"), *_PRESS],
        [_in_basket_c("red_block"), *_PRESSED],
        {"red_block": _RED},
    ),
    _long(
        "put_the_green_block_in_the_drawer_and_close_it",
        "put the green block in the drawer and close it",
        [*_pp_drawer("green_block"), *_PUSH],
        [*_CLOSED, _in_drawer("green_block")],
        {"green_block": _GREEN, **_DRAWER_IS_OPEN},
    ),
    _long(
        "put_the_bowl_on_the_plate_and_the_red_block_in_the_basket",
        "put the bowl on the plate and the red block in the basket",
        [*_pp_plate("bowl"), *_pp_basket("red_block")],
        [_on_plate("bowl"), _in_basket_c("red_block")],
        {"bowl": _BOWL, "red_block": _RED},
    ),
    _long(
        "stack_the_red_block_on_the_green_block_and_put_the_bowl_in_the_basket",
        "stack the red block on the green block and put the bowl in the basket",
        [*skills.pick_and_place("red_block", "green_block", 2 * _B + 0.006), *_pp_basket("bowl")],
        [
            Condition(
                "in_box", "red_block", "green_block", (0.015, 0.015), 2 * _B - 0.008, 2 * _B + 0.008
            ),
            _in_basket_c("bowl"),
        ],
        {"red_block": _RED, "green_block": _GREEN, "bowl": _BOWL},
    ),
    _long(
        "close_the_drawer_and_put_the_red_block_on_the_plate",
        "close the drawer and put the red block on the plate",
        [*_PUSH, *_pp_plate("red_block")],
        [*_CLOSED, _on_plate("red_block")],
        {"red_block": _RED, **_DRAWER_IS_OPEN},
    ),
)

SUITE_TASKS: dict[str, tuple[TaskSpec, ...]] = {
    "spatial": SPATIAL_TASKS,
    "object": OBJECT_TASKS,
    "goal": GOAL_TASKS,
    "long": LONG_TASKS,
}
TASKS: dict[str, TaskSpec] = {t.name: t for suite in SUITE_TASKS.values() for t in suite}


# ---------------------------------------------------------------------------------------------
# Tasks as arrays: one compiled step/reset serves every task (and a suite can be vmapped over).
MAX_PHASES = 20  # two pick-and-places (long suite); shorter experts repeat their last phase
MAX_CONDS = 4
INIT_NAMES = tuple(DEFAULT_INIT)  # fixed order of the goal scene's sampled quantities
_KIND = {"in_box": 1, "joint_lt": 2, "joint_gt": 3, "not_in_box": 4}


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
    half, zlo, zhi, val = (
        np.zeros((k, 2), np.float32),
        np.zeros(k, np.float32),
        np.zeros(k, np.float32),
        np.zeros(k, np.float32),
    )
    for i, c in enumerate(spec.success):
        if c.kind not in _KIND:
            raise ValueError(f"unknown condition kind {c.kind!r} in task {spec.name!r}")
        kind[i] = _KIND[c.kind]
        if c.kind in ("in_box", "not_in_box"):
            ca[i], cb[i] = site_id(c.a), site_id(c.b)
        else:
            ca[i] = qpos_adr(c.a)
        half[i], zlo[i], zhi[i], val[i] = c.half, c.z_lo, c.z_hi, c.value
    ranges = spec.init_ranges()
    layout = init_layout(spec.scene)
    names = [n for n, _ in layout]
    unknown = set(ranges) - set(names)
    if unknown:
        raise KeyError(
            f"task {spec.name!r}: unknown init entries {sorted(unknown)}; known: {names}"
        )
    lo, hi = [], []
    for n, dims in layout:
        r = np.asarray(ranges[n], np.float32)
        r = r if r.ndim == 2 else r[None]
        if r.shape != (dims, 2):
            raise ValueError(
                f"task {spec.name!r}: init range of {n!r} needs {dims} (lo, hi) pairs, "
                f"got {r.tolist()}"
            )
        if np.any(r[:, 0] > r[:, 1]):
            raise ValueError(f"task {spec.name!r}: init range of {n!r} has lo > hi: {r.tolist()}")
        lo += list(r[:, 0])
        hi += list(r[:, 1])
    j = jnp.asarray
    return TaskParams(
        wp_ref=j(pad(wps.ref)),
        wp_offset=j(pad(wps.offset)),
        wp_grip=j(pad(wps.grip)),
        wp_freeze=j(pad(wps.freeze)),
        wp_tol=j(pad(wps.tol)),
        wp_min=j(pad(wps.min_steps)),
        wp_max=j(pad(wps.max_steps)),
        wp_speed=j(pad(wps.speed)),
        n_phases=j(p, jnp.int32),
        c_kind=j(kind),
        c_a=j(ca),
        c_b=j(cb),
        c_half=j(half),
        c_zlo=j(zlo),
        c_zhi=j(zhi),
        c_value=j(val),
        init_lo=j(np.array(lo, np.float32)),
        init_hi=j(np.array(hi, np.float32)),
        max_steps=j(spec.max_steps, jnp.int32),
    )


def success(params: TaskParams, d) -> jax.Array:
    """The task predicate: bool scalar, all conditions hold on mjx.Data `d` (fresh kinematics)."""
    pa, pb = d.site_xpos[params.c_a % d.site_xpos.shape[0]], d.site_xpos[params.c_b]  # [K, 3]
    dz = pa[:, 2] - pb[:, 2]
    in_box = (
        jnp.all(jnp.abs(pa[:, :2] - pb[:, :2]) <= params.c_half, axis=-1)
        & (dz >= params.c_zlo)
        & (dz <= params.c_zhi)
    )
    q = d.qpos[params.c_a]
    ok = jnp.select(
        [params.c_kind == 1, params.c_kind == 2, params.c_kind == 3, params.c_kind == 4],
        [in_box, q < params.c_value, q > params.c_value, ~in_box],
        True,
    )
    return jnp.all(ok)


def task_key_id(task: str) -> int:
    """crc32 of the task name as a non-negative int32: the integer folded into a seed's key to give
    a task its own key stream, whatever its position in a suite (collection's `replay_key`, the
    evaluation protocol's initial states). Changing it changes every collected demo and every
    evaluation's initial states."""
    return zlib.crc32(task.encode("utf-8")) & 0x7FFFFFFF
