"""Demonstration collection, the data side: which tasks need demos, the rollouts of
`envs.collect` run for them, and their episodes written as LIBERO-layout HDF5 (SPEC §4-5).

    python -m leevla_jax.data.collect --suite goal --episodes 50 --out data/   # the CLI

Writes `<out>/<suite>/<task>_demo.hdf5` (LIBERO's file naming), one file per task, through
`write_task_file` (atomic: a killed run leaves no half-written file). A rerun skips tasks whose
file is complete (validates, holds >= `episodes` demos at the requested image size, with the
env's instruction and this code's COLLECTION_VERSION). The physics (keys, noise, the jitted
rollout, slot recycling, which episodes are kept, rendering) is `envs/collect.py`'s; this module
only groups the tasks, calls `envs.collect.rollout_group` and writes what it returns. A demo's
rewards / dones are LIBERO's zeros with a final 1; its `states` rows are (time, qpos, qvel).
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from envs import collect as rollouts
from leevla_jax import fileio
from leevla_jax.data.libero_hdf5 import DatasetError, inspect_task_file, write_task_file


@dataclasses.dataclass
class TaskResult:
    task: str
    path: str
    skipped: bool = False
    demos: int = 0
    attempts: int = 0  # attempts launched (including those stopped as unneeded)
    successes: int = 0  # episodes that succeeded (kept or not)
    failures: int = 0  # episodes that reached max_steps without success
    frames: int = 0
    seconds: float = 0.0  # this task's share of the rollout + render + write time
    complete: bool = True

    @property
    def success_rate(self) -> float:
        """Expert success rate over SETTLED episodes (those stopped early are not counted)."""
        n = self.successes + self.failures
        return self.successes / n if n else float("nan")


@dataclasses.dataclass
class CollectSummary:
    suite: str
    out_dir: str
    tasks: list[TaskResult]
    seconds: float
    compile_seconds: float = 0.0  # first rounds (they include compilation)
    timings: list = dataclasses.field(
        default_factory=list
    )  # per group of tasks (RolloutFns.timings)

    @property
    def files(self) -> list[str]:
        return [t.path for t in self.tasks if os.path.exists(t.path)]

    def to_json(self) -> dict:
        settled = sum(t.successes + t.failures for t in self.tasks)
        suc = sum(t.successes for t in self.tasks)
        return {
            "suite": self.suite,
            "out_dir": self.out_dir,
            "seconds": round(self.seconds, 2),
            "compile_seconds": round(self.compile_seconds, 2),
            "episodes": sum(t.demos for t in self.tasks if not t.skipped),
            "attempts": sum(t.attempts for t in self.tasks),
            "expert_success_rate": suc / settled if settled else None,
            "frames": sum(t.frames for t in self.tasks if not t.skipped),
            "skipped": [t.task for t in self.tasks if t.skipped],
            "incomplete": [t.task for t in self.tasks if not t.complete],
            "tasks": [dict(dataclasses.asdict(t), success_rate=t.success_rate) for t in self.tasks],
            "timings": self.timings,
        }


def task_file_name(task: str) -> str:
    """LIBERO names a task's file `<task>_demo.hdf5`; anything but [A-Za-z0-9_.-] becomes '_'."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", task) + "_demo.hdf5"


def demo_from_record(rec: dict) -> dict:
    """An episode record of `envs.collect` (proprio = ee_pos 3, ee_ori 3, gripper 2) in the
    file layout's keys (docs/DATA.md §1); `executed_actions` when the record has them (DART)."""
    demo = {
        "obs/agentview_rgb": rec["agentview_rgb"],
        "obs/eye_in_hand_rgb": rec["eye_in_hand_rgb"],
        "obs/ee_pos": rec["proprio"][:, :3],
        "obs/ee_ori": rec["proprio"][:, 3:6],
        "obs/gripper_states": rec["proprio"][:, 6:8],
        "obs/joint_states": rec["joint_states"],
        "actions": rec["actions"],
        "states": rec["states"],
    }
    if "executed_actions" in rec:
        demo["executed_actions"] = rec["executed_actions"]
    return demo


# Bumped when what the demos contain changes, so that a cached file of an older collection is
# recollected instead of reused. 2: noise on the position dims only, canonical proprio
# orientation (envs/robot.py). (Files stamped 3 came from a withdrawn expert: they do not match
# 2 and are recollected.) 4: the experts hold 3 steps after closing / opening the fingers, not
# 16 / 10 (envs/skills.py GRIP_HOLD_STEPS). (5 and 6 stamped unmerged jittered-hover experiments,
# sessions 17-18.) 7: the scenes' constraint solver is Newton, not CG (envs/scene.py).
COLLECTION_VERSION = 7


def _env_kwargs(info) -> dict:
    try:
        kw = json.loads(info.attrs["env_args"])["env_kwargs"]
    except (KeyError, TypeError, ValueError, AttributeError):
        return {}
    return kw if isinstance(kw, dict) else {}


def incomplete_reason(
    path: str, episodes: int, image_size: int, instruction: str, dart_noise: float = 0.0
) -> str | None:
    """Why the cached file at `path` is not reused (None: it is complete). A file of another
    `dart_noise` (absent = 0, the files before it existed) is not reused: its labels differ."""
    if not os.path.exists(path):
        return "missing"
    try:
        info = inspect_task_file(path)
    except (DatasetError, OSError) as e:
        return str(e).splitlines()[0]
    if len(info.demos) < episodes:
        return f"{len(info.demos)} demos, {episodes} wanted"
    if info.language_instruction != instruction:
        return f"another instruction ({info.language_instruction!r})"
    if not all(d.image_hw == (image_size, image_size) for d in info.demos):
        return f"images are not {image_size}x{image_size}"
    kw = _env_kwargs(info)
    if kw.get("collection_version") != COLLECTION_VERSION:
        return (
            f"collection version {kw.get('collection_version')}, this code's is "
            f"{COLLECTION_VERSION}"
        )
    try:
        stamped = float(kw.get("dart_noise", 0.0))
    except (TypeError, ValueError):
        stamped = None
    if stamped != float(dart_noise):
        return f"dart_noise {kw.get('dart_noise', 0.0)!r}, {dart_noise} wanted"
    return None


@dataclasses.dataclass
class _TaskJob:
    name: str
    env: Any
    path: str
    result: TaskResult


def collect_tasks(
    jobs: list[_TaskJob],
    cfg: rollouts.CollectConfig,
    *,
    image_size: int,
    compression: str | None = "gzip",
    progress=None,
    phys_env=None,
    render_env=None,
    shared: bool = False,
) -> dict:
    """Collects demos for `jobs` (tasks of ONE scene if shared, else a single task) and writes
    their files, task by task as their episodes come back. Fills each job's TaskResult; returns
    host timings (`envs.collect.rollout_group`'s)."""
    episodes, timings = rollouts.rollout_group(
        [j.env for j in jobs],
        [j.name for j in jobs],
        cfg,
        progress=progress,
        phys_env=phys_env,
        render_env=render_env,
        shared=shared,
    )
    t1 = time.perf_counter()
    for j, ep in zip(jobs, episodes, strict=True):
        r = j.result
        r.attempts, r.successes, r.failures = ep.attempts, ep.successes, ep.failures
        r.complete = len(ep.records) >= cfg.episodes
        if ep.records:
            write_task_file(
                j.path,
                [demo_from_record(x) for x in ep.records],
                language_instruction=j.env.instruction,
                env_name=j.name,
                problem_name=j.name,
                env_args={
                    "image_size": image_size,
                    "max_steps": int(j.env.max_steps),
                    "action_noise": cfg.action_noise,
                    "seed": cfg.seed,
                    "collection_version": COLLECTION_VERSION,
                    # Written only when used, so the files of a plain collection are unchanged.
                    **({"dart_noise": cfg.dart_noise} if cfg.dart_noise > 0 else {}),
                },
                demo_attrs=[
                    {"seed": cfg.seed, "attempt": a, "action_noise": cfg.action_noise}
                    for a in ep.kept
                ],
                compression=compression,
            )
        r.demos = len(ep.records)
        r.frames = int(sum(len(x["actions"]) for x in ep.records))
        # The rollout time split by attempts, plus this task's own render + write time.
        t2 = time.perf_counter()
        r.seconds = ep.rollout_seconds + t2 - t1
        t1 = t2
    return timings


def _make(make_env, task, image_size, **kw):
    try:
        return make_env(task, image_size=image_size, **kw)
    except TypeError:
        if not kw:
            raise
        return make_env(task, image_size=image_size)


def collect_suite(
    suite: str,
    episodes: int,
    out_dir: str,
    *,
    seed: int = 0,
    image_size: int = 64,
    batch: int | None = None,
    action_noise: float = 0.01,
    tasks: Sequence[str] | None = None,
    overwrite: bool = False,
    progress: bool = True,
    shared: bool | None = None,
    compression: str | None = "gzip",
    make_env: Callable | None = None,
    suites: dict[str, list[str]] | None = None,
    **cfg_kw,
) -> CollectSummary:
    """Collects every task of `suite` ("all" = every suite) into `out_dir/<suite>/`.

    Returns a CollectSummary (its `.files` are the task files, ready for `LiberoDataset`).
    shared: the shared-scene rollout path (None: when every env supports it, see envs/collect.py);
    compression: the image filter of `write_task_file`. make_env / suites default to `envs.make` /
    `envs.SUITES` (overridable for tests); extra keyword arguments go to `envs.collect.CollectConfig`
    (segment, max_attempts_factor, render_chunk).
    """
    if make_env is None or suites is None:
        import envs

        make_env = make_env or envs.make
        suites = suites or envs.SUITES
    names = list(suites) if suite == "all" else [suite]
    for s in names:
        if s not in suites:
            raise ValueError(f"unknown suite {s!r}; valid: {', '.join(suites)} or 'all'")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    unknown = [t for t in tasks or () if not any(t in suites[s] for s in names)]
    if unknown:
        raise ValueError(
            f"--tasks: {', '.join(unknown)} not in suite {suite!r}; valid: "
            f"{', '.join(t for s in names for t in suites[s])}"
        )
    cfg = rollouts.CollectConfig(
        episodes=episodes, seed=seed, batch=batch, action_noise=action_noise, **cfg_kw
    )
    t_start = time.perf_counter()
    bar = None
    todo = [(s, t) for s in names for t in suites[s] if tasks is None or t in tasks]
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=len(todo) * episodes, desc=f"collect {suite}", unit="demo", file=sys.stderr
        )
    results: list[TaskResult] = []
    compile_s = 0.0
    timings: list[dict] = []
    try:
        pending: list[_TaskJob] = []
        for s, task in todo:
            path = os.path.join(out_dir, s, task_file_name(task))
            env = make_env(task, image_size=image_size)
            res = TaskResult(task=task, path=path)
            results.append(res)
            reason = incomplete_reason(path, episodes, image_size, env.instruction, cfg.dart_noise)
            if reason not in (None, "missing") and not overwrite:
                print(f"collect: recollecting {path}: {reason}", file=sys.stderr, flush=True)
            if not overwrite and reason is None:
                info = inspect_task_file(path)
                res.skipped, res.demos, res.frames = True, len(info.demos), info.num_frames
                if bar is not None:
                    bar.update(episodes)
                continue
            pending.append(_TaskJob(task, env, path, res))
        # Group the pending tasks: one group per scene on the shared path, else one per task.
        use_shared = (
            all(rollouts.supports_shared(j.env) for j in pending) if shared is None else shared
        )
        groups: dict[str, list[_TaskJob]] = {}
        for j in pending:
            key = rollouts.scene_fingerprint(j.env) if use_shared else j.name
            groups.setdefault(key, []).append(j)
        for group in groups.values():
            phys = _make(make_env, group[0].name, image_size, render=False) if use_shared else None
            tm = collect_tasks(
                group,
                cfg,
                image_size=image_size,
                compression=compression,
                progress=bar,
                phys_env=phys,
                render_env=group[0].env if use_shared else None,
                shared=use_shared,
            )
            compile_s += tm["first_round_s"]
            timings.append({"tasks": [j.name for j in group], "shared": use_shared, **tm})
    finally:
        if bar is not None:
            bar.close()
    return CollectSummary(
        suite=suite,
        out_dir=out_dir,
        tasks=results,
        seconds=time.perf_counter() - t_start,
        compile_seconds=compile_s,
        timings=timings,
    )


def format_summary(summary: CollectSummary) -> str:
    j = summary.to_json()
    lines = [f"{'task':44s} {'demos':>5s} {'expert':>9s} {'frames':>7s} {'sec':>7s}"]
    for t in summary.tasks:
        rate = "skipped" if t.skipped else f"{t.successes}/{t.successes + t.failures}"
        lines.append(
            f"{t.task:44s} {t.demos:5d} {rate:>9s} {t.frames:7d} {t.seconds:7.1f}"
            + ("" if t.complete else "  INCOMPLETE")
        )
    rate = j["expert_success_rate"]
    lines.append(
        f"suite {summary.suite}: {j['episodes']} new episodes, expert success rate "
        f"{'n/a' if rate is None else f'{100 * rate:.1f}%'} (settled episodes), "
        f"{j['frames']} frames, {summary.seconds:.1f} s (first round incl. compile: "
        f"{summary.compile_seconds:.1f} s); skipped (complete): {len(j['skipped'])}"
    )
    return "\n".join(lines)


def summary_from_json(j: dict) -> CollectSummary:
    """Inverse of `CollectSummary.to_json` (the derived fields are recomputed from the tasks)."""
    fields = {f.name for f in dataclasses.fields(TaskResult)}
    tasks = [TaskResult(**{k: v for k, v in t.items() if k in fields}) for t in j["tasks"]]
    return CollectSummary(
        suite=j["suite"],
        out_dir=j["out_dir"],
        tasks=tasks,
        seconds=j["seconds"],
        compile_seconds=j["compile_seconds"],
        timings=list(j["timings"]),
    )


def merge_summaries(
    parts: Sequence[dict], *, suite: str, out_dir: str, order: Sequence[str], seconds: float
) -> CollectSummary:
    """One summary from the workers' `to_json()` dicts: tasks in `order` (their file paths, the
    single-process order; paths no worker reported are left out), `seconds` = the parent's wall
    time, compile_seconds = the largest worker's (they compile at the same time), timings =
    every worker's groups, each tagged with its worker's index ("worker")."""
    by_path: dict[str, TaskResult] = {}
    timings: list = []
    for w, j in enumerate(parts):
        s = summary_from_json(j)
        for t in s.tasks:
            if t.path in by_path:
                raise ValueError(f"merge_summaries: task file {t.path} reported by two workers")
            by_path[t.path] = t
        timings += [{"worker": w, **tm} for tm in s.timings]
    return CollectSummary(
        suite=suite,
        out_dir=out_dir,
        tasks=[by_path[p] for p in order if p in by_path],
        seconds=seconds,
        compile_seconds=max((j["compile_seconds"] for j in parts), default=0.0),
        timings=timings,
    )


def write_summary(summary: CollectSummary, path: str) -> None:
    """`summary.to_json()` as JSON at `path`, atomically (NaN allowed: a skipped task's rate)."""
    with fileio.atomic_path(path) as tmp, open(tmp, "w") as fh:
        json.dump(summary.to_json(), fh, indent=1)
