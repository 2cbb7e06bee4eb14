"""MuJoCo MJX manipulation scenes, tasks, scripted experts, renderer and demo collection.

Public API (SPEC §4, interfaces (A)):
    envs.SUITES: dict[str, list[str]]       suite -> task names (spatial, object, goal, long)
    envs.SUITE_SCENES: dict[str, str]       suite -> scene name (envs/scene.py SCENES)
    envs.make(task, *, image_size=64, **kw) -> envs.env.Env
    envs.brax_name(task) -> str              the task's name in brax's registry
    envs.register_brax_envs()                registers every task with brax (done on import of envs.env)

Every task gets an `envs.env.Env` (a `brax.envs.base.Env`), which loads the task's scene
(`spec.scene`) and samples that scene's initial-state quantities (`tasks.init_layout`): same API
and physics code for all scenes.
"""

from __future__ import annotations

import functools

from envs import tasks as _tasks

SUITES: dict[str, list[str]] = {s: [t.name for t in ts] for s, ts in _tasks.SUITE_TASKS.items()}
SUITE_SCENES: dict[str, str] = {s: ts[0].scene for s, ts in _tasks.SUITE_TASKS.items()}
BRAX_PREFIX = "leevla"


def brax_name(task: str) -> str:
    """`leevla_<suite>_<task>`, e.g. `leevla_goal_open_the_drawer`: the name under which
    `brax.envs.get_environment(name, **make_kwargs)` builds the task's env."""
    for suite, names in SUITES.items():
        if task in names:
            return f"{BRAX_PREFIX}_{suite}_{task}"
    raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(sorted(_tasks.TASKS))}")


def register_brax_envs() -> list[str]:
    """Registers every task with brax (idempotent); returns the registered names."""
    from brax import envs as brax_envs  # imported lazily: brax pulls in its own physics pipelines

    names = []
    for task in _tasks.TASKS:
        brax_envs.register_environment(brax_name(task), functools.partial(make, task))
        names.append(brax_name(task))
    return names


def make(task: str, *, image_size: int = 64, **kwargs):
    """Builds the env of a task by name. kwargs: expert_noise, ik_iters, render, observation
    ("pixels" or "state"; see Env)."""
    if task not in _tasks.TASKS:
        valid = ", ".join(sorted(_tasks.TASKS))
        raise ValueError(f"unknown task {task!r}; valid tasks: {valid}")
    from envs.env import Env  # imported lazily: building MJX models is not free

    return Env(_tasks.TASKS[task], image_size=image_size, **kwargs)


__all__ = ["SUITES", "SUITE_SCENES", "BRAX_PREFIX", "brax_name", "make", "register_brax_envs"]
