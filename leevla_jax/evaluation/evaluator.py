"""Suite-level evaluation: builds the episode table of the protocol, runs it through the jitted
rollout and collects per-episode outcomes (SPEC §7).

The episode table of a scene (its tasks × seeds × episodes, tasks mixed) is one queue through
`rollout.rollout_queue`: min(batch_size, episodes) slots, each slot given the next pending
episode when its own ends (rollout.py's docstring), so one compiled call per scene group.
`recycle=False` runs the table in fixed batches of `rollout.rollout_batch` instead (each to the
longest horizon of its tasks; the reference the benchmark compares with; the same outcomes up to
rounding). Videos are filmed by the queue itself (their episodes first, `record`) when they fit in
its slots, else, and without recycling, by a separate recording `rollout_batch`."""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from leevla_jax.data import tokenizer
from leevla_jax.evaluation.protocol import EvalProtocol, initial_state_keys
from leevla_jax.evaluation.rollout import (
    Controller,
    rollout_batch,
    rollout_python_loop,
    rollout_queue,
)


@dataclasses.dataclass
class SuiteOutcome:
    suite: str
    tasks: list[str]
    instructions: list[str]
    success: np.ndarray  # bool[tasks, seeds, episodes]
    success_step: np.ndarray  # i32[tasks, seeds, episodes], -1 = never
    diverged: np.ndarray  # bool[tasks, seeds, episodes]
    final_qpos: np.ndarray  # f32[tasks, seeds, episodes, nq]
    seconds: float
    # task -> clips u8[T, H, W, 3]: episodes 0.. of the first seed, to their end (T: their steps)
    # when filmed in the evaluation's own rollout, else to the longest horizon of their scene
    videos: dict[str, list[np.ndarray]] = dataclasses.field(default_factory=dict)


def suite_tasks(suite: str, tasks: list[str] | None = None) -> list[str]:
    """The suite's task names (or the given subset of them), in the suite's order; ValueError
    naming an unknown suite or task."""
    import envs

    if suite not in envs.SUITES:
        raise ValueError(f"unknown suite {suite!r}; valid suites: {', '.join(sorted(envs.SUITES))}")
    unknown = sorted(set(tasks or []) - set(envs.SUITES[suite]))
    if unknown:
        raise ValueError(f"tasks {unknown} are not in suite {suite!r}: {envs.SUITES[suite]}")
    return [t for t in envs.SUITES[suite] if tasks is None or t in tasks]


def make_suite_envs(suite: str, image_size: int, tasks: list[str] | None = None):
    """The envs of a suite (or of a subset of its tasks), without per-step rendering (the
    evaluator renders at query time)."""
    import envs

    return [
        envs.make(task, image_size=image_size, render=False) for task in suite_tasks(suite, tasks)
    ]


def _scene_signature(env):
    m = env.mj_model
    return (m.nq, m.nv, m.nu, m.nbody, m.ngeom, m.nsite, m.ncam)


def token_table(instructions: list[str], controller: Controller | None = None):
    """Encode all instructions with one padded length (a multiple of 16, ≥ 16), with the
    controller's tokenizer (byte-level when it has none)."""
    if controller is not None and controller.tokenize is not None:
        return controller.tokenize(instructions)
    return tokenizer.padded_table(tokenizer.ByteTokenizer(), instructions)


def evaluate_suite(
    suite: str,
    make_controller: Callable[[object], Controller],
    protocol: EvalProtocol,
    *,
    image_size: int,
    videos_per_task: int = 0,
    progress: bool = True,
    envs_list=None,
    recycle: bool = True,
    shard: tuple[int, int] = (0, 1),
) -> SuiteOutcome:
    """Evaluate every task × seed × episode of a suite with the jitted rollout (recycle: slot
    recycling, else fixed batches; module docstring). The progress bar advances per scene group
    with recycling (one jitted call each), per batch without.

    shard = (w, n): only the episodes e with e % n == w, and of the videos those of such
    episodes (eval.py's worker w of n, evaluation/workers.py); the other entries of the outcome
    stay unset (success False, success_step -1) for `workers.merge_outcomes` to fill."""
    start = time.perf_counter()
    envs_list = envs_list or make_suite_envs(suite, image_size)
    tasks = [e.name for e in envs_list]
    instructions = [e.instruction for e in envs_list]
    n_seeds, n_eps = len(protocol.seeds), protocol.episodes
    success = np.zeros((len(tasks), n_seeds, n_eps), bool)
    success_step = np.full((len(tasks), n_seeds, n_eps), -1, np.int32)
    diverged = np.zeros((len(tasks), n_seeds, n_eps), bool)
    final_qpos = np.zeros((len(tasks), n_seeds, n_eps, envs_list[0].mj_model.nq), np.float32)
    videos = {}
    groups: dict[tuple, list[int]] = {}
    for i, env in enumerate(envs_list):
        groups.setdefault(_scene_signature(env), []).append(i)
    n_mine = len(shard_episodes(n_eps, shard))  # episodes per task and seed in this shard
    total = len(tasks) * n_seeds * n_mine
    bar = tqdm(total=total, desc=f"eval {suite}", unit="ep", disable=not progress)
    for task_ids in groups.values():
        env = envs_list[task_ids[0]]
        controller = make_controller(env)
        protocol.query_interval(controller.chunk)  # replan_every <= the chunk, before any work
        tokens, token_mask = token_table(instructions, controller)
        horizon = protocol.wait_steps + max(envs_list[i].max_steps for i in task_ids)
        size = min(protocol.batch_size, n_seeds * n_mine * len(task_ids))
        table, filmed = episode_queue(
            task_ids, n_seeds, n_eps, videos_per_task, size if recycle else 0, shard
        )
        keys = {
            (i, s): initial_state_keys(tasks[i], protocol.seeds[s], n_eps)
            for i in task_ids
            for s in range(n_seeds)
        }
        arrays = _episode_arrays(envs_list, keys, tokens, token_mask, protocol)
        if recycle:
            out = jax.device_get(
                rollout_queue(
                    env,
                    controller,
                    *arrays(table),
                    jax.random.key(17),
                    batch=size,
                    wait_steps=protocol.wait_steps,
                    replan_every=protocol.replan_every,
                    temporal_ensemble=protocol.temporal_ensemble,
                    record=filmed,
                    record_steps=horizon if filmed else 0,
                )
            )
            parts = [(table, out)]
            for j, (i, _, _) in enumerate(table[:filmed]):
                videos.setdefault(tasks[i], []).append(out["frames"][: out["frame_count"][j], j])
        else:
            parts = (
                (
                    table[lo : lo + size],
                    _run_batch(
                        env, controller, arrays, protocol, horizon, table[lo : lo + size], size
                    ),
                )
                for lo in range(0, len(table), size)
            )
        for rows, out in parts:
            for j, (i, s, e) in enumerate(rows):
                success[i, s, e] = out["success"][j]
                success_step[i, s, e] = out["success_step"][j]
                diverged[i, s, e] = out["diverged"][j]
                final_qpos[i, s, e] = out["final_qpos"][j]
            bar.update(len(rows))
        video_rows = video_episodes(task_ids, n_eps, videos_per_task, shard)
        if video_rows and not filmed:  # a separate recording rollout (the horizon's frames)
            for lo in range(0, len(video_rows), protocol.batch_size):
                part = video_rows[lo : lo + protocol.batch_size]
                out = _run_batch(
                    env, controller, arrays, protocol, horizon, part, len(part), record=len(part)
                )
                frames = np.asarray(out["frames"])  # [T, R, H, W, 3]
                for j, (i, _, e) in enumerate(part):
                    videos.setdefault(tasks[i], []).append(frames[:, j])
    bar.close()
    return SuiteOutcome(
        suite,
        tasks,
        instructions,
        success,
        success_step,
        diverged,
        final_qpos,
        time.perf_counter() - start,
        videos,
    )


def shard_episodes(n_eps: int, shard: tuple[int, int] = (0, 1)) -> list[int]:
    """Episode indices of shard (w, n): e in [0, n_eps) with e % n == w."""
    w, n = shard
    if not 0 <= w < n:
        raise ValueError(f"shard {shard}: need 0 <= w < n")
    return list(range(w, n_eps, n))


def video_episodes(
    task_ids: list[int], n_eps: int, videos_per_task: int, shard: tuple[int, int] = (0, 1)
) -> list[tuple]:
    """The filmed episodes: the first `videos_per_task` of each task, first seed (of those, the
    shard's)."""
    mine = set(shard_episodes(n_eps, shard))
    return [(i, 0, e) for i in task_ids for e in range(min(videos_per_task, n_eps)) if e in mine]


def episode_queue(
    task_ids: list[int],
    n_seeds: int,
    n_eps: int,
    videos_per_task: int,
    slots: int,
    shard: tuple[int, int] = (0, 1),
) -> tuple[list[tuple[int, int, int]], int]:
    """The episode table of a scene, (task, seed index, episode) for each of its tasks, and how
    many of its first rows the queue films. The video episodes (`video_episodes`) go first when
    they fit in the `slots` (0: not filmed by the queue):
    they start at step 0 in slots 0.. (rollout_queue's `record`). An episode's outcome does not
    depend on its slot, up to the last-bit rounding of another compiled program, which contact-rich
    physics can amplify (docs/EVALUATION.md, "Slot recycling")."""
    eps = shard_episodes(n_eps, shard)
    table = [(i, s, e) for i in task_ids for s in range(n_seeds) for e in eps]
    videos = video_episodes(task_ids, n_eps, videos_per_task, shard)
    if not 0 < len(videos) <= slots:
        return table, 0
    first = set(videos)
    return videos + [row for row in table if row not in first], len(videos)


def _episode_arrays(envs_list, keys, tokens, token_mask, protocol):
    """rows [(task, seed, episode)] -> (task_params, reset_keys, tokens, token_mask, limits), each
    with a leading axis over the rows."""
    from envs.batching import stack_trees

    params = {i: e.params for i, e in enumerate(envs_list)}
    limits = {i: protocol.wait_steps + e.max_steps for i, e in enumerate(envs_list)}
    return lambda rows: (
        stack_trees([params[i] for i, _, _ in rows]),
        jnp.stack([keys[(i, s)][e] for i, s, e in rows]),
        jnp.asarray(tokens[[i for i, _, _ in rows]]),
        jnp.asarray(token_mask[[i for i, _, _ in rows]]),
        jnp.asarray([limits[i] for i, _, _ in rows], jnp.int32),
    )


def _run_batch(env, controller, arrays, protocol, horizon, rows, size, record: int = 0):
    """rollout_batch on rows, padded to `size` by repeating the last one (one compiled shape)."""
    padded = rows + [rows[-1]] * (size - len(rows))
    return jax.device_get(
        rollout_batch(
            env,
            controller,
            *arrays(padded),
            jax.random.key(17),
            horizon=horizon,
            wait_steps=protocol.wait_steps,
            record=record,
            replan_every=protocol.replan_every,
            temporal_ensemble=protocol.temporal_ensemble,
        )
    )


def evaluate_python_loop(
    suite_envs, make_controller, protocol: EvalProtocol, episodes: list[tuple[int, int, int]]
) -> list[dict]:
    """The plain Python-loop evaluator on chosen (task index, seed index, episode) triples."""
    base = suite_envs[0]  # one scene: the first env's functions serve every task
    controller = make_controller(base)
    tokens, token_mask = token_table([e.instruction for e in suite_envs], controller)
    results = []
    for i, s, e in episodes:
        env = suite_envs[i]
        key = initial_state_keys(env.name, protocol.seeds[s], protocol.episodes)[e]
        results.append(
            rollout_python_loop(
                base,
                controller,
                env.params,
                key,
                tokens[i],
                token_mask[i],
                protocol.wait_steps + env.max_steps,
                jax.random.key(17),
                wait_steps=protocol.wait_steps,
                replan_every=protocol.replan_every,
                temporal_ensemble=protocol.temporal_ensemble,
            )
        )
    return results
