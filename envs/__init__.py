"""MuJoCo MJX manipulation scenes, tasks, scripted experts, renderer and demo collection.

Public API (SPEC §4, interfaces (A)):
    envs.SUITES: dict[str, list[str]]       suite -> task names (spatial, object, goal, long)
    envs.SUITE_SCENES: dict[str, str]       suite -> scene name (envs/scene.py SCENES)
    envs.make(task, *, image_size=64, **kw) -> envs.env.Env

Every task gets an `envs.env.Env`, which loads the task's scene (`spec.scene`) and samples that
scene's initial-state quantities (`tasks.init_layout`): same API and physics code for all scenes.
"""

from __future__ import annotations

from envs import tasks as _tasks

SUITES: dict[str, list[str]] = {s: [t.name for t in ts] for s, ts in _tasks.SUITE_TASKS.items()}
SUITE_SCENES: dict[str, str] = {s: ts[0].scene for s, ts in _tasks.SUITE_TASKS.items()}


def make(task: str, *, image_size: int = 64, **kwargs):
  """Builds the env of a task by name. kwargs: expert_noise, ik_iters, render (see Env)."""
  if task not in _tasks.TASKS:
    valid = ", ".join(sorted(_tasks.TASKS))
    raise ValueError(f"unknown task {task!r}; valid tasks: {valid}")
  from envs.env import Env  # imported lazily: building MJX models is not free
  return Env(_tasks.TASKS[task], image_size=image_size, **kwargs)


__all__ = ["SUITES", "SUITE_SCENES", "make"]
