"""Skill primitives for the scripted experts: waypoint state machines as plain data (SPEC §4).

A skill (reach, grasp, lift, place, push, press, pull, open/close) expands to a list of
`Waypoint`s. A task's expert is the concatenation of its skills' waypoints; the env compiles the
list into arrays (`compile_waypoints`) and tracks the current phase in `State.info`
(`phase`, `phase_t`, `phase_ref`), so new suites are written as data, not code.

Waypoint semantics (all distances in metres, world frame, targets are for the tool site):
  target[i] = pos(ref[i])[i] + offset[i]   for each axis i, ref = one site name or one per axis;
  freeze    = use the ref positions captured when the phase was entered (e.g. "lift 15 cm from
              where the object was", "pull from where the handle was") instead of live ones;
  grip      = gripper command (-1 open, +1 close) held during the phase;
  speed     = cap on the norm of the position action (1 = 0.05 m per step);
  the phase advances when |target - tool| < tol and at least min_steps steps were spent in it,
  or after max_steps steps (a time-out, so a stuck expert moves on and fails visibly).
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from envs import scene

HOVER = 0.12  # hover height above a grasp / place reference
# Control steps the expert holds still after closing (grasp) or opening (place) the fingers. The
# fingers move within one step (force-limited servo, docs/ENVS.md), so every later step of the
# hold is the same image and proprio with a different label: at such a state a regressed policy
# cannot tell when the hold ends, and the median of the labels it is trained on says "keep
# holding" (a 16-step hold stalled the `mini` policy closed on the block, docs/RESULTS.md session
# 16). Short holds keep the demos' states telling the policy what comes next.
GRIP_HOLD_STEPS = 3


@dataclasses.dataclass(frozen=True)
class Waypoint:
    ref: str | tuple[str, str, str]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grip: float = -1.0
    freeze: bool = False
    tol: float = 0.01
    min_steps: int = 0
    max_steps: int = 60
    speed: float = 1.0


def reach(site: str, height: float = HOVER, grip: float = -1.0) -> list[Waypoint]:
    """Hover above `site` (live)."""
    return [Waypoint(site, (0.0, 0.0, height), grip=grip, tol=0.015)]


def grasp(site: str, z: float = 0.0) -> list[Waypoint]:
    """From the hover pose: descend in stages onto `site` + z, then close and hold
    GRIP_HOLD_STEPS (SPEC §9 closed for ~1 s; here a lift one step after the close held the
    block in every probe, docs/RESULTS.md session 16)."""
    return [
        Waypoint(site, (0.0, 0.0, z + 0.04), tol=0.01, speed=0.6),
        Waypoint(site, (0.0, 0.0, z), tol=0.005, speed=0.3, max_steps=40),
        Waypoint(site, (0.0, 0.0, z), grip=1.0, freeze=True, tol=1.0, min_steps=GRIP_HOLD_STEPS),
    ]


def lift(site: str, height: float = 0.15) -> list[Waypoint]:
    """Raise the (grasped) object `height` above where it was when the lift started."""
    return [Waypoint(site, (0.0, 0.0, height), grip=1.0, freeze=True, tol=0.02, speed=0.8)]


def retreat(height: float = 0.10, grip: float = -1.0) -> list[Waypoint]:
    """Move the tool straight up from where it is."""
    return [Waypoint("tool", (0.0, 0.0, height), grip=grip, freeze=True, tol=0.02)]


def place(
    site: str, z: float, hover: float = 0.15, dxy: tuple[float, float] = (0.0, 0.0)
) -> list[Waypoint]:
    """Carry the grasped object above `site` (+ `dxy`), lower it until the tool is at `site` + z,
    open, retreat. `dxy` places a second object beside a first one (e.g. two blocks in the basket)."""
    dx, dy = dxy
    return [
        Waypoint(site, (dx, dy, hover), grip=1.0, tol=0.015, speed=0.8, max_steps=80),
        Waypoint(site, (dx, dy, z + 0.03), grip=1.0, tol=0.008, speed=0.5),
        Waypoint(site, (dx, dy, z), grip=1.0, tol=0.006, speed=0.25, max_steps=40),
        Waypoint(site, (dx, dy, z), grip=-1.0, freeze=True, tol=1.0, min_steps=GRIP_HOLD_STEPS),
        *retreat(0.10),
    ]


def pick_and_place(
    obj: str, target: str, place_z: float, dxy: tuple[float, float] = (0.0, 0.0)
) -> list[Waypoint]:
    return [*reach(obj), *grasp(obj), *lift(obj), *place(target, place_z, dxy=dxy)]


def press(site: str, depth: float) -> list[Waypoint]:
    """Press a button whose top face is `site`: closed fingers, tips `depth` below the top."""
    z = scene.TOOL_TIP - depth
    return [
        Waypoint(site, (0.0, 0.0, 0.08), grip=1.0, tol=0.01),
        Waypoint(site, (0.0, 0.0, 0.02 + scene.TOOL_TIP), grip=1.0, tol=0.008, speed=0.5),
        Waypoint(site, (0.0, 0.0, z), grip=1.0, tol=0.008, speed=0.3, min_steps=4, max_steps=30),
        *retreat(0.08, grip=1.0),
    ]


def pull(handle: str, anchor: str, to: tuple[float, float, float]) -> list[Waypoint]:
    """Hook the closed fingers behind a bar handle (between bar and drawer front), then drag the
    tool to `anchor` + `to` (anchor = a static site, so the goal does not move with the drawer)."""
    gap = scene.HANDLE_STANDOFF / 2
    return [
        Waypoint(handle, (0.0, gap, 0.12), grip=1.0, tol=0.012),
        Waypoint(handle, (0.0, gap, 0.0), grip=1.0, tol=0.006, speed=0.5),
        Waypoint(anchor, to, grip=1.0, tol=0.01, speed=0.5, max_steps=80),
        *retreat(0.10, grip=1.0),
    ]


def push_handle(handle: str, anchor: str, to: tuple[float, float, float]) -> list[Waypoint]:
    """Close a drawer: closed fingers in front of the handle bar, then push to `anchor` + `to`."""
    gap = scene.HANDLE_STANDOFF / 2
    return [
        Waypoint(handle, (0.0, -gap, 0.12), grip=1.0, tol=0.012),
        Waypoint(handle, (0.0, -gap, 0.0), grip=1.0, tol=0.006, speed=0.5),
        Waypoint(anchor, to, grip=1.0, tol=0.01, speed=0.5, max_steps=80),
        *retreat(0.10, grip=1.0),
    ]


def push(obj: str, goal: str, back: float = 0.07) -> list[Waypoint]:
    """Push `obj` along +x until its centre reaches `goal`'s x (keeping the object's y)."""
    reach_x = -(back)
    contact = -(
        scene.BLOCK_HALF + 2 * scene.PAD_HALF[0]
    )  # closed pads touching the block's -x face
    return [
        Waypoint(obj, (reach_x, 0.0, 0.10), grip=1.0, tol=0.012),
        Waypoint(obj, (reach_x, 0.0, 0.0), grip=1.0, tol=0.006, speed=0.5),
        Waypoint(
            (goal, obj, obj),
            (contact, 0.0, 0.0),
            grip=1.0,
            freeze=True,
            tol=0.008,
            speed=0.35,
            max_steps=80,
        ),
        *retreat(0.10, grip=1.0),
    ]


@dataclasses.dataclass(frozen=True)
class CompiledWaypoints:
    """Arrays [P, ...] over the P phases of an expert (numpy; closed over as constants in jit)."""

    ref: np.ndarray  # i32[P, 3] site id per axis
    offset: np.ndarray  # f32[P, 3]
    grip: np.ndarray  # f32[P]
    freeze: np.ndarray  # bool[P]
    tol: np.ndarray  # f32[P]
    min_steps: np.ndarray  # i32[P]
    max_steps: np.ndarray  # i32[P]
    speed: np.ndarray  # f32[P]


def compile_waypoints(wps: Sequence[Waypoint], site_id) -> CompiledWaypoints:
    """`site_id(name) -> int` resolves site names (KeyError names an unknown site)."""
    if not wps:
        raise ValueError("an expert needs at least one waypoint")
    refs = [(w.ref,) * 3 if isinstance(w.ref, str) else tuple(w.ref) for w in wps]
    return CompiledWaypoints(
        ref=np.array([[site_id(n) for n in r] for r in refs], np.int32),
        offset=np.array([w.offset for w in wps], np.float32),
        grip=np.array([w.grip for w in wps], np.float32),
        freeze=np.array([w.freeze for w in wps], bool),
        tol=np.array([w.tol for w in wps], np.float32),
        min_steps=np.array([w.min_steps for w in wps], np.int32),
        max_steps=np.array([w.max_steps for w in wps], np.int32),
        speed=np.array([w.speed for w in wps], np.float32),
    )
