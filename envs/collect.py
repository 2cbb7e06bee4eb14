"""Demonstration collection: jitted, vmapped scripted-expert rollouts -> LIBERO-layout HDF5 (SPEC §4-5).

    python -m envs.collect --suite goal --episodes 50 --out data/
    python -m envs.collect --suite all --episodes 50 --out data/
    python -m envs.collect --suite goal --episodes 50 --out data/ --workers 1   # one process

`--workers N` (default min(2, cores)) splits the tasks over N `python -m envs.collect` child
processes and merges their summaries (section "Process-level parallelism" below; one MJX rollout
keeps only about one of this machine's two cores busy). The files are the same as one process's.

Writes `<out>/<suite>/<task>_demo.hdf5` (LIBERO's file naming), one file per task, through
`leevla_jax.data.write_task_file` (atomic: a killed run leaves no half-written file). A rerun
skips tasks whose file is complete (validates, holds >= `episodes` demos at the requested image
size, with the env's instruction).

Continuous rollout with slot recycling. B slots (default 64; never more than 128 envs in one
vmapped MJX call, SPEC §9 — and 128 slots of the full goal rollout hung here, see docs/DATA.md) are
stepped in segments of `segment` control steps: one jitted `jax.lax.scan` over steps of a
`jax.vmap` over slots; each step is `a = clip(expert_action(state, key) + N(0, action_noise²) on
dims 0–2, −1, 1)` then `step`. Between segments the host copies the records out; a slot whose
episode succeeded, failed (reached its task's `max_steps`) or is no longer needed gets a new
attempt: a vmapped reset of the fresh slots merged per slot (`jnp.where`) into the batch state.
So the batch never waits for its slowest episode.

Two paths, chosen automatically:
  * shared scene (fast): when the env exposes the task-agnostic API of envs/env.py
    (`params`, `reset_with`, `step_with`, `expert_action_with`, `data_from_qpos`, `render`), one
    compiled rollout serves every task of a suite: the slots mix all tasks that still need demos
    (per-slot task params), physics runs with rendering OFF, and only the frames of the
    kept episodes are rendered afterwards from their recorded qpos (`render(data_from_qpos(q))`,
    the same kinematics + renderer as the in-step observation) — no pixels are spent on failed
    episodes or on the steps after success.
  * generic (interface (A) only: `reset`, `step`, `expert_action`, obs images): one task at a
    time, images recorded from `state.obs` during the rollout.

Episode identity: attempt n of task τ uses key fold_in(fold_in(PRNGKey(seed), crc32(τ)), n), split
into (reset key, rollout key) — independent of the batch it ran in (`replay_key`). A demo is
frames 0..t_s where t_s is the first step after which `info["success"]` holds (within the task's
`max_steps`): (obs_t, a_t) pairs with obs_t observed BEFORE a_t is applied (LIBERO's replay script
pairs each action with the observation after it; we keep the causal pairing a policy is trained
on). rewards / dones are LIBERO's zeros with a final 1; `states` rows are (time, qpos, qvel).

Which episodes are kept: the first `episodes` successful attempts of each task in attempt order —
an unbiased sample of the initial-state distribution (a task is done when it has that many
successes and no earlier attempt is still running). New attempts are launched for a task while
its running attempts are fewer than 1.25 × its remaining deficit, so the tail costs little; at
most `max_attempts_factor × episodes` attempts per task (then the file holds what succeeded and
the summary flags the task INCOMPLETE; a rerun tries again).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import io
import json
import math
import os
import re
import signal
import sys
import time
import zlib
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from leevla_jax.data import DatasetError, inspect_task_file, write_task_file

MAX_VMAP_ENVS = 128  # SPEC §9: hard limit per vmapped MJX call
DEFAULT_SHARED_BATCH = 64  # measured: 128 slots of the full goal rollout hung (futex waits)
_SHARED_API = ("params", "reset_with", "step_with", "expert_action_with", "data_from_qpos", "render")


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """episodes: successful demos per task; batch: slots (None: `default_batch`); segment: control
    steps per jitted scan between slot recycling; action_noise: std of the Gaussian added to the
    expert's position dims 0–2 (action units: 1 = 5 cm; 0.01 = 0.5 mm per step: the
    grasp experts kept 16/16 at 0.01 and 0.0 but only ~1/40 at 0.05, whose 2.5 mm jitter per
    step defeats their 5 mm phase tolerances). The rotation dims 3–5 get no noise: the
    fixed-orientation experts never rotate, so noise there is pure label noise the policy cannot
    learn (with it, 1.0 of a trained mini policy's L_action of 1.32 was those three dims); kept
    at exactly 0 they are constant dims, normalized to 0 (SPEC §5). max_attempts_factor: attempts per task are bounded by
    ceil(factor × episodes); render_chunk: frames per vmapped render call (shared path)."""
    episodes: int = 50
    image_size: int = 64
    seed: int = 0
    batch: int | None = None
    segment: int = 10
    action_noise: float = 0.01
    max_attempts_factor: float = 4.0
    render_chunk: int = 128
    compression: str | None = "gzip"
    shared: bool | None = None   # None: auto-detect the shared-scene path


@dataclasses.dataclass
class TaskResult:
    task: str
    path: str
    skipped: bool = False
    demos: int = 0
    attempts: int = 0    # attempts launched (including those stopped as unneeded)
    successes: int = 0   # episodes that succeeded (kept or not)
    failures: int = 0    # episodes that reached max_steps without success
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
    compile_seconds: float = 0.0   # first rounds (they include compilation)
    timings: list = dataclasses.field(default_factory=list)  # per group of tasks (RolloutFns.timings)

    @property
    def files(self) -> list[str]:
        return [t.path for t in self.tasks if os.path.exists(t.path)]

    def to_json(self) -> dict:
        settled = sum(t.successes + t.failures for t in self.tasks)
        suc = sum(t.successes for t in self.tasks)
        return {
            "suite": self.suite, "out_dir": self.out_dir, "seconds": round(self.seconds, 2),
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


def task_key(seed: int, task: str) -> jax.Array:
    """A per-task key that does not depend on the task's position in a suite."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), zlib.crc32(task.encode()) & 0x7FFFFFFF)


def replay_key(seed: int, task: str, attempt: int) -> tuple[jax.Array, jax.Array]:
    """(reset key, rollout key) of attempt `attempt` of `task` (stored as the demo's attrs)."""
    k_reset, k_run = jax.random.split(jax.random.fold_in(task_key(seed, task), attempt))
    return k_reset, k_run


def step_keys(key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per control step: (next rollout key, expert key, noise key)."""
    key, k_exp, k_noise = jax.random.split(key, 3)
    return key, k_exp, k_noise


def noisy_action(expert: jax.Array, k_noise: jax.Array, action_noise: float) -> jax.Array:
    """clip(expert + N(0, action_noise²) on the position dims 0–2, −1, 1): the action executed
    (and recorded). See CollectConfig for why rotation and gripper get none."""
    mask = jnp.asarray([1.0] * 3 + [0.0] * 4, jnp.float32)
    a = expert + action_noise * mask * jax.random.normal(k_noise, (7,)) if action_noise > 0 else expert
    return jnp.clip(a, -1.0, 1.0).astype(jnp.float32)


def arm_qpos_adr(env) -> np.ndarray:
    """qpos addresses of the arm joints (`joint_states`): `env.ids.arm_qpos` when the env has it
    (envs/robot.py), else the model's hinge joints in order (at most 7)."""
    ids = getattr(env, "ids", None)
    if ids is not None and getattr(ids, "arm_qpos", None) is not None:
        return np.asarray(ids.arm_qpos)
    m = env.mj_model
    hinge = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    if not hinge:
        raise ValueError("model has no hinge joints: cannot derive joint_states")
    return np.array([m.jnt_qposadr[j] for j in hinge[:7]])


def _strong(x):
    # A weak-typed leaf (e.g. `jnp.array(0.0)` in reset) makes the segment function's input avals
    # differ between the first call (state from reset) and later ones (state from step), which
    # silently recompiles the whole rollout.
    x = jnp.asarray(x)
    return jax.lax.convert_element_type(x, x.dtype) if getattr(x, "weak_type", False) else x


def supports_shared(env) -> bool:
    return all(hasattr(env, a) for a in _SHARED_API)


def _scene_fingerprint(env) -> str:
    m = env.mj_model
    h = hashlib.sha1()
    for a in (m.geom_size, m.geom_pos, m.body_pos, m.geom_type, m.jnt_type, m.cam_pos):
        h.update(np.ascontiguousarray(a).tobytes())
    return f"{type(env).__name__}/{m.nq}/{m.nv}/{m.ngeom}/{h.hexdigest()}"


# ----------------------------------------------------------------------------------------------
# Jitted rollout pieces.
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass
class RolloutFns:
    reset: Callable          # (params [B], keys [B]) -> states
    segment: Callable        # (params, states, keys) -> (states, keys, records [B, S, ...])
    render: Callable | None  # qpos [R, nq] -> (agentview u8[R,H,W,3], eye_in_hand u8[R,H,W,3])
    shared: bool
    segment_len: int
    merge: Callable = None   # (mask [B], fresh, old) -> per-slot select (slot recycling)
    # Host-side timings (seconds): first calls include compilation.
    timings: dict = dataclasses.field(default_factory=lambda: {
        "reset_first_s": None, "segment_first_s": None, "render_first_s": None,
        "segment_s": 0.0, "segment_calls": 0, "env_steps": 0,
        "render_s": 0.0, "render_calls": 0, "frames_rendered": 0})


def make_rollout_fns(env, *, segment: int, action_noise: float, joint_adr: np.ndarray,
                     shared: bool, render_env=None) -> RolloutFns:
    """Builds the jitted functions (module docstring). records per step:
    proprio f32[8], joint_states f32[J], states f32[1+nq+nv], actions f32[7], success bool (after
    the action), plus qpos f32[nq] (shared path) or agentview_rgb / eye_in_hand_rgb (generic)."""
    joint_adr = jnp.asarray(joint_adr)

    if shared:
        reset_fn = lambda p, k: env.reset_with(p, k)
        step_fn = lambda p, s, a: env.step_with(p, s, a)
        expert_fn = lambda p, s, k: env.expert_action_with(p, s, k)
    else:
        reset_fn = lambda p, k: env.reset(k)
        step_fn = lambda p, s, a: env.step(s, a)
        expert_fn = lambda p, s, k: env.expert_action(s, k)

    def one_step(params, carry, _):
        state, key = carry
        key, k_exp, k_noise = step_keys(key)
        action = noisy_action(expert_fn(params, state, k_exp), k_noise, action_noise)
        d = state.data
        rec = {
            "proprio": state.obs["proprio"].astype(jnp.float32),
            "joint_states": d.qpos[joint_adr].astype(jnp.float32),
            "states": jnp.concatenate([jnp.reshape(d.time, (1,)), d.qpos, d.qvel]).astype(jnp.float32),
            "actions": action,
        }
        if shared:
            rec["qpos"] = d.qpos
        else:
            rec["agentview_rgb"] = state.obs["agentview_rgb"]
            rec["eye_in_hand_rgb"] = state.obs["eye_in_hand_rgb"]
        nxt = step_fn(params, state, action)
        rec["success"] = jnp.asarray(nxt.info["success"], bool)
        return (nxt, key), rec

    def segment_one(params, state, key):
        (state, key), rec = jax.lax.scan(lambda c, x: one_step(params, c, x), (state, key), None,
                                         length=segment)
        return state, key, rec

    def reset_one(params, key):
        return jax.tree_util.tree_map(_strong, reset_fn(params, key))

    render = None
    if shared:
        renv = render_env if render_env is not None else env

        def render_one(qpos):
            d = renv.data_from_qpos(qpos)
            return renv.render(d, "agentview")[0], renv.render(d, "eye_in_hand")[0]
        render = jax.jit(jax.vmap(render_one))
    def merge(mask, fresh, old):
        """Per slot: the fresh (reset) pytree where mask [B] is True, else the old one."""
        def pick(f, o):
            return jnp.where(jnp.reshape(mask, mask.shape + (1,) * (f.ndim - 1)), f, o)
        return jax.tree_util.tree_map(pick, fresh, old)

    return RolloutFns(reset=jax.jit(jax.vmap(reset_one)), segment=jax.jit(jax.vmap(segment_one)),
                      render=render, shared=shared, segment_len=segment, merge=jax.jit(merge))


def _stack_params(params: list):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)


class _Scheduler:
    """Slot bookkeeping of the continuous rollout (module docstring): which (task, attempt) each
    of the B slots runs, its step count, the outcome of every attempt, and the records of the
    attempts that may still be kept. Pure host-side Python; deterministic."""

    def __init__(self, n_tasks: int, batch: int, need: list[int], budget: int, horizons: list[int]):
        self.B, self.need, self.budget, self.horizons = batch, list(need), budget, horizons
        self.task = np.full(batch, -1, np.int64)       # -1 = idle slot
        self.attempt = np.full(batch, -1, np.int64)
        self.steps = np.zeros(batch, np.int64)
        self.next_attempt = [0] * n_tasks
        self.outcome: list[dict[int, int]] = [dict() for _ in range(n_tasks)]  # attempt -> t_s | -1
        self.records: dict[tuple[int, int], list[dict]] = {}
        self.done = [need[t] <= 0 for t in range(n_tasks)]

    def running(self, t: int) -> int:
        return int(np.sum(self.task == t))

    def successes(self, t: int) -> int:
        return sum(v >= 0 for v in self.outcome[t].values())

    def kept(self, t: int) -> list[int]:
        """The first need[t] successful attempts, once settled (every earlier attempt finished)."""
        out = []
        running = set(int(a) for a, tt in zip(self.attempt, self.task) if tt == t)
        for a in range(self.next_attempt[t]):
            if a in running:
                return []
            if self.outcome[t].get(a, -1) >= 0:
                out.append(a)
                if len(out) == self.need[t]:
                    return out
        return []

    def _wants(self, t: int) -> bool:
        if self.done[t] or self.next_attempt[t] >= self.budget:
            return False
        deficit = self.need[t] - self.successes(t)
        return deficit > 0 and self.running(t) < math.ceil(1.25 * deficit)

    def refill(self) -> list[int]:
        """Assigns new attempts to idle slots (task with the largest deficit first); returns
        the slots to reset."""
        fresh = []
        for i in np.flatnonzero(self.task < 0):
            cands = [t for t in range(len(self.need)) if self._wants(t)]
            if not cands:
                break
            t = max(cands, key=lambda u: (self.need[u] - self.successes(u) - self.running(u), -u))
            self.task[i], self.attempt[i], self.steps[i] = t, self.next_attempt[t], 0
            self.records[(t, self.next_attempt[t])] = []
            self.next_attempt[t] += 1
            fresh.append(int(i))
        return fresh

    def observe(self, out: dict) -> None:
        """Consumes one segment's records (numpy, [B, S, ...])."""
        S = out["success"].shape[1]
        for i in np.flatnonzero(self.task >= 0):
            t, a = int(self.task[i]), int(self.attempt[i])
            n = int(np.clip(self.horizons[t] - self.steps[i], 0, S))
            hits = np.flatnonzero(out["success"][i, :n])
            keep = int(hits[0]) + 1 if hits.size else n
            self.records[(t, a)].append({k: v[i, :keep] for k, v in out.items() if k != "success"})
            if hits.size:
                self.outcome[t][a] = int(self.steps[i] + hits[0])
            elif self.steps[i] + n >= self.horizons[t]:
                self.outcome[t][a] = -1
                del self.records[(t, a)]
            self.steps[i] += S
            if a in self.outcome[t]:
                self.task[i] = self.attempt[i] = -1
        for t in range(len(self.need)):
            if not self.done[t] and (self.kept(t) or (self.next_attempt[t] >= self.budget
                                                      and self.running(t) == 0)):
                self.done[t] = True
                for i in np.flatnonzero(self.task == t):   # still running but never needed
                    del self.records[(t, int(self.attempt[i]))]
                    self.task[i] = self.attempt[i] = -1

    def finished(self) -> bool:
        return all(self.done)


def run_scheduler(fns: RolloutFns, params_all, sched: _Scheduler, *, seed: int,
                  task_names: list[str], progress=None) -> None:
    """Steps the B slots segment by segment, recycling finished slots with new attempts
    (reset + per-slot select), until every task has its demos or its attempt budget is spent."""
    B = sched.B
    tm = fns.timings
    state = keys = None
    reported = [0] * len(task_names)
    while not sched.finished():
        fresh = sched.refill()
        if state is None and not fresh:
            break
        if fresh:
            idx = np.where(sched.task >= 0, sched.task, 0)
            params_b = jax.tree_util.tree_map(lambda x: x[jnp.asarray(idx)], params_all)
            rk = [replay_key(seed, task_names[sched.task[i]], int(sched.attempt[i])) if i in fresh
                  else (jax.random.PRNGKey(0), jax.random.PRNGKey(0)) for i in range(B)]
            t0 = time.perf_counter()
            new_state = fns.reset(params_b, jnp.stack([k[0] for k in rk]))
            new_keys = jnp.stack([k[1] for k in rk])
            if state is None:
                state, keys = new_state, new_keys
            else:
                mask = jnp.asarray(np.isin(np.arange(B), fresh))
                state = fns.merge(mask, new_state, state)
                keys = fns.merge(mask, new_keys, keys)
            jax.block_until_ready(state)
            if tm["reset_first_s"] is None:
                tm["reset_first_s"] = time.perf_counter() - t0
        if not np.any(sched.task >= 0):
            break
        t0 = time.perf_counter()
        state, keys, out = fns.segment(params_b, state, keys)
        out = jax.device_get(out)
        dt = time.perf_counter() - t0
        if tm["segment_first_s"] is None:
            tm["segment_first_s"] = dt   # compile + one segment; excluded from the rates
        else:
            tm["segment_s"] += dt
            tm["segment_calls"] += 1
            tm["env_steps"] += B * out["success"].shape[1]
        sched.observe(out)
        if progress is not None:
            for t in range(len(task_names)):
                k = min(sched.successes(t), sched.need[t])
                if k > reported[t]:
                    progress.update(k - reported[t])
                    reported[t] = k
            progress.set_postfix_str(", ".join(
                f"{task_names[t][:16]} {reported[t]}/{sched.need[t]}" for t in range(len(task_names))
                if not sched.done[t])[:120])


def render_records(fns: RolloutFns, recs: list[dict], chunk: int) -> None:
    """Shared path: fills rec["agentview_rgb"] / rec["eye_in_hand_rgb"] from rec["qpos"] in
    fixed-size vmapped calls (the last one padded), so the render function compiles once."""
    qpos = np.concatenate([r["qpos"] for r in recs])
    n = len(qpos)
    views = ([], [])
    for s in range(0, n, chunk):
        q = qpos[s:s + chunk]
        pad = chunk - len(q)
        if pad:
            q = np.concatenate([q, np.repeat(q[-1:], pad, 0)])
        t0 = time.perf_counter()
        a, w = jax.device_get(fns.render(jnp.asarray(q)))
        dt = time.perf_counter() - t0
        tm = fns.timings
        if tm["render_first_s"] is None:
            tm["render_first_s"] = dt
        else:
            tm["render_s"] += dt
            tm["render_calls"] += 1
            tm["frames_rendered"] += chunk
        views[0].append(a[:chunk - pad])
        views[1].append(w[:chunk - pad])
    agent, wrist = np.concatenate(views[0]), np.concatenate(views[1])
    pos = 0
    for r in recs:
        L = len(r["qpos"])
        r["agentview_rgb"], r["eye_in_hand_rgb"] = agent[pos:pos + L], wrist[pos:pos + L]
        pos += L


def _demo_from_record(rec: dict) -> dict:
    return {
        "obs/agentview_rgb": rec["agentview_rgb"], "obs/eye_in_hand_rgb": rec["eye_in_hand_rgb"],
        "obs/ee_pos": rec["proprio"][:, :3], "obs/ee_ori": rec["proprio"][:, 3:6],
        "obs/gripper_states": rec["proprio"][:, 6:8], "obs/joint_states": rec["joint_states"],
        "actions": rec["actions"], "states": rec["states"],
    }


# Bumped when what the demos contain changes, so that a cached file of an older collection is
# recollected instead of reused. 2: noise on the position dims only, canonical proprio
# orientation (envs/robot.py). (3 was the withdrawn tilt-deadband expert of session 3: its
# files do not match 2 and are recollected.)
COLLECTION_VERSION = 2


def _collection_version(info) -> int | None:
    try:
        return json.loads(info.attrs["env_args"])["env_kwargs"].get("collection_version")
    except (KeyError, TypeError, ValueError, AttributeError):
        return None


def _is_complete(path: str, episodes: int, image_size: int, instruction: str) -> bool:
    return _incomplete_reason(path, episodes, image_size, instruction) is None


def _incomplete_reason(path: str, episodes: int, image_size: int, instruction: str) -> str | None:
    """Why the cached file at `path` is not reused (None: it is complete)."""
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
    if _collection_version(info) != COLLECTION_VERSION:
        return f"collection version {_collection_version(info)}, this code's is {COLLECTION_VERSION}"
    return None


def default_batch(episodes: int, shared: bool) -> int:
    """Slots: 64 on the shared path (a 128-slot rollout of the goal scene deadlocked on this CPU in
    JAX's batched LAPACK kernels, SPEC §9; 64 ran), else ~1.25 × episodes rounded up to 8, <= 64."""
    if shared:
        return DEFAULT_SHARED_BATCH
    return int(min(DEFAULT_SHARED_BATCH, max(8, math.ceil(episodes * 1.25 / 8) * 8)))


# ----------------------------------------------------------------------------------------------
# Collection driver.
# ----------------------------------------------------------------------------------------------

@dataclasses.dataclass
class _TaskJob:
    name: str
    env: Any
    path: str
    result: TaskResult


def collect_tasks(jobs: list[_TaskJob], cfg: CollectConfig, *, progress=None, phys_env=None,
                  render_env=None, shared: bool = False) -> dict:
    """Collects demos for `jobs` (tasks of ONE scene if shared, else a single task) and writes
    their files. Returns host timings (RolloutFns.timings + batch, attempts)."""
    env0 = phys_env if phys_env is not None else jobs[0].env
    batch = cfg.batch or default_batch(cfg.episodes * len(jobs), shared)
    if not 1 <= batch <= MAX_VMAP_ENVS:
        raise ValueError(f"batch must be in [1, {MAX_VMAP_ENVS}] (SPEC §9), got {batch}")
    fns = make_rollout_fns(env0, segment=cfg.segment, action_noise=cfg.action_noise,
                           joint_adr=arm_qpos_adr(env0), shared=shared, render_env=render_env)
    names = [j.name for j in jobs]
    params_all = (_stack_params([j.env.params for j in jobs]) if shared
                  else jnp.zeros((len(jobs),), jnp.int32))
    sched = _Scheduler(len(jobs), batch, [cfg.episodes] * len(jobs),
                       math.ceil(cfg.max_attempts_factor * cfg.episodes),
                       [int(j.env.max_steps) for j in jobs])
    t0 = time.perf_counter()
    run_scheduler(fns, params_all, sched, seed=cfg.seed, task_names=names, progress=progress)
    rollout_s = time.perf_counter() - t0
    for t, j in enumerate(jobs):
        t1 = time.perf_counter()
        r = j.result
        r.attempts = sched.next_attempt[t]
        r.successes = sched.successes(t)
        r.failures = sum(v < 0 for v in sched.outcome[t].values())
        keep = sched.kept(t) or sorted(a for a, v in sched.outcome[t].items() if v >= 0)[: cfg.episodes]
        recs = []
        for a in keep:
            rec = {k: np.concatenate([b[k] for b in sched.records[(t, a)]]) for k in sched.records[(t, a)][0]}
            assert len(rec["actions"]) == sched.outcome[t][a] + 1
            recs.append(rec)
        if shared and recs:
            render_records(fns, recs, cfg.render_chunk)
        r.complete = len(recs) >= cfg.episodes
        if recs:
            write_task_file(j.path, [_demo_from_record(x) for x in recs],
                            language_instruction=j.env.instruction, env_name=j.name,
                            problem_name=j.name,
                            env_args={"image_size": cfg.image_size, "max_steps": int(j.env.max_steps),
                                      "action_noise": cfg.action_noise, "seed": cfg.seed,
                                      "collection_version": COLLECTION_VERSION},
                            demo_attrs=[{"seed": cfg.seed, "attempt": a, "action_noise": cfg.action_noise}
                                        for a in keep],
                            compression=cfg.compression)
        for a in keep:
            sched.records.pop((t, a), None)
        r.demos = len(recs)
        r.frames = int(sum(len(x["actions"]) for x in recs))
        # Rollout time split by attempts; render + write time is the task's own.
        r.seconds = rollout_s * r.attempts / max(sum(sched.next_attempt), 1) + time.perf_counter() - t1
    fns.timings["first_round_s"] = (fns.timings["reset_first_s"] or 0.0) + (fns.timings["segment_first_s"] or 0.0)
    fns.timings["batch"] = batch
    fns.timings["rollout_s"] = rollout_s
    return fns.timings


def _make(make_env, task, image_size, **kw):
    try:
        return make_env(task, image_size=image_size, **kw)
    except TypeError:
        if not kw:
            raise
        return make_env(task, image_size=image_size)


def collect_suite(suite: str, episodes: int, out_dir: str, *, seed: int = 0, image_size: int = 64,
                  batch: int | None = None, action_noise: float = 0.01,
                  tasks: Sequence[str] | None = None, overwrite: bool = False,
                  progress: bool = True, shared: bool | None = None,
                  make_env: Callable | None = None,
                  suites: dict[str, list[str]] | None = None, **cfg_kw) -> CollectSummary:
    """Collects every task of `suite` ("all" = every suite) into `out_dir/<suite>/`.

    Returns a CollectSummary (its `.files` are the task files, ready for `LiberoDataset`).
    make_env / suites default to `envs.make` / `envs.SUITES` (overridable for tests); extra
    keyword arguments go to CollectConfig (segment, max_attempts_factor, render_chunk, ...).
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
        raise ValueError(f"--tasks: {', '.join(unknown)} not in suite {suite!r}; valid: "
                         f"{', '.join(t for s in names for t in suites[s])}")
    cfg = CollectConfig(episodes=episodes, image_size=image_size, seed=seed, batch=batch,
                        action_noise=action_noise, shared=shared, **cfg_kw)
    t_start = time.perf_counter()
    bar = None
    todo = [(s, t) for s in names for t in suites[s] if tasks is None or t in tasks]
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(todo) * episodes, desc=f"collect {suite}", unit="demo", file=sys.stderr)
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
            reason = _incomplete_reason(path, episodes, image_size, env.instruction)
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
        use_shared = all(supports_shared(j.env) for j in pending) if cfg.shared is None else cfg.shared
        groups: dict[str, list[_TaskJob]] = {}
        for j in pending:
            key = _scene_fingerprint(j.env) if use_shared else j.name
            groups.setdefault(key, []).append(j)
        for group in groups.values():
            phys = _make(make_env, group[0].name, image_size, render=False) if use_shared else None
            tm = collect_tasks(group, cfg, progress=bar, phys_env=phys,
                               render_env=group[0].env if use_shared else None, shared=use_shared)
            compile_s += tm["first_round_s"]
            timings.append({"tasks": [j.name for j in group], "shared": use_shared, **tm})
    finally:
        if bar is not None:
            bar.close()
    return CollectSummary(suite=suite, out_dir=out_dir, tasks=results,
                          seconds=time.perf_counter() - t_start, compile_seconds=compile_s,
                          timings=timings)


def format_summary(summary: CollectSummary) -> str:
    j = summary.to_json()
    lines = [f"{'task':44s} {'demos':>5s} {'expert':>9s} {'frames':>7s} {'sec':>7s}"]
    for t in summary.tasks:
        rate = "skipped" if t.skipped else f"{t.successes}/{t.successes + t.failures}"
        lines.append(f"{t.task:44s} {t.demos:5d} {rate:>9s} {t.frames:7d} {t.seconds:7.1f}"
                     + ("" if t.complete else "  INCOMPLETE"))
    rate = j["expert_success_rate"]
    lines.append(f"suite {summary.suite}: {j['episodes']} new episodes, expert success rate "
                 f"{'n/a' if rate is None else f'{100 * rate:.1f}%'} (settled episodes), "
                 f"{j['frames']} frames, {summary.seconds:.1f} s (first round incl. compile: "
                 f"{summary.compile_seconds:.1f} s); skipped (complete): {len(j['skipped'])}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Process-level parallelism (`--workers N`).
# ----------------------------------------------------------------------------------------------
# One MJX rollout under XLA CPU keeps ~1.07 of this machine's 2 cores busy (docs/DATA.md §5), so
# the parent splits the tasks over N child processes (`python -m envs.collect --tasks <subset>`),
# each a complete single-process collection, and merges their summaries. Episode identity does not
# depend on the batch (module docstring), so the files equal a single-process collection's.

WORKER_STDERR_TAIL = 4000   # characters of a failed worker's stderr quoted in the report


def default_workers() -> int:
    """min(2, usable cores): 2 fills this 2-core machine; more would only duplicate the compile
    (and the physics' memory) on machines of this size. 1 on a single core."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:   # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


def task_cost(task: str) -> float:
    """Expected cost of collecting `task`: its horizon `max_steps` (envs/tasks.py). The recorded
    mean demo lengths follow it (docs/DATA.md §7.1: drawer / button / push 33–46 frames at
    horizons 100–160, pick-and-place 70–87 at 220), and a slot's steps are the cost."""
    from envs.tasks import TASKS
    return float(TASKS[task].max_steps)


def split_tasks(tasks: Sequence[str], costs: Sequence[float], n: int) -> list[list[str]]:
    """Longest-processing-time split: tasks by decreasing cost (ties: input order), each to the
    worker with the least total cost so far (ties: lowest index). -> at most n non-empty lists,
    each in the input order. Deterministic."""
    if len(tasks) != len(costs):
        raise ValueError(f"split_tasks: {len(tasks)} tasks but {len(costs)} costs")
    if n < 1:
        raise ValueError(f"split_tasks: need n >= 1 workers, got {n}")
    load = [0.0] * n
    owner: dict[int, int] = {}
    for i in sorted(range(len(tasks)), key=lambda i: (-costs[i], i)):
        w = min(range(n), key=lambda w: (load[w], w))
        owner[i] = w
        load[w] += costs[i]
    parts = [[tasks[i] for i in range(len(tasks)) if owner[i] == w] for w in range(n)]
    return [p for p in parts if p]


def summary_from_json(j: dict) -> CollectSummary:
    """Inverse of `CollectSummary.to_json` (the derived fields are recomputed from the tasks)."""
    fields = {f.name for f in dataclasses.fields(TaskResult)}
    tasks = [TaskResult(**{k: v for k, v in t.items() if k in fields}) for t in j["tasks"]]
    return CollectSummary(suite=j["suite"], out_dir=j["out_dir"], tasks=tasks, seconds=j["seconds"],
                          compile_seconds=j["compile_seconds"], timings=list(j["timings"]))


def merge_summaries(parts: Sequence[dict], *, suite: str, out_dir: str, order: Sequence[str],
                    seconds: float) -> CollectSummary:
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
    return CollectSummary(suite=suite, out_dir=out_dir, tasks=[by_path[p] for p in order if p in by_path],
                          seconds=seconds,
                          compile_seconds=max((j["compile_seconds"] for j in parts), default=0.0),
                          timings=timings)


def worker_argv(args: argparse.Namespace, tasks: Sequence[str], summary_json: str) -> list[str]:
    """The `python -m envs.collect` arguments of one worker: the parent's options with `tasks`,
    `summary_json` and --workers 1 (tests check that every option is forwarded)."""
    argv = ["--suite", args.suite, "--episodes", str(args.episodes), "--out", args.out,
            "--seed", str(args.seed), "--image-size", str(args.image_size),
            "--action-noise", repr(args.action_noise), "--segment", str(args.segment)]
    argv += ["--batch", str(args.batch)] if args.batch is not None else []
    argv += ["--overwrite"] if args.overwrite else []
    argv += ["--no-shared"] if args.no_shared else []
    return argv + ["--summary-json", summary_json, "--workers", "1", "--tasks", *tasks]


def worker_environ(environ: dict) -> dict:
    """The workers' environment: the MJX flag (envs/xla.py) and this checkout first on the path,
    so the children run this code whatever the working directory."""
    from envs.xla import with_mjx_flag
    env = with_mjx_flag(environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [environ.get("PYTHONPATH", "")] if p])
    return env


@dataclasses.dataclass
class WorkerRun:
    argv: list[str]
    returncode: int | None = None
    seconds: float = 0.0
    max_rss_mb: float = 0.0
    stderr_tail: str = ""


def _pump(src, dst, tail: bytearray) -> None:
    """Copies a child's stderr to ours as it comes (its progress bar stays live) and keeps the
    last WORKER_STDERR_TAIL bytes for the failure report."""
    while True:
        chunk = os.read(src.fileno(), 65536)
        if not chunk:
            return
        try:
            dst.write(chunk if not isinstance(dst, io.TextIOBase) else chunk.decode(errors="replace"))
            dst.flush()
        except (OSError, ValueError):
            pass
        tail += chunk
        del tail[:-WORKER_STDERR_TAIL]


def run_workers(commands: Sequence[list[str]], env: dict, *, poll_s: float = 0.2,
                stderr=None) -> list[WorkerRun]:
    """Runs the commands as concurrent child processes and waits for all of them (a failing one
    does not stop the others: their files are complete and a rerun skips them). Their stdout is
    discarded (the parent prints the merged summary), their stderr forwarded to `stderr` (default:
    ours). On any exception in the parent — KeyboardInterrupt, or the SystemExit our SIGTERM
    handler raises — the children still running get SIGTERM, then SIGKILL after 10 s."""
    import subprocess
    import threading
    dst = stderr if stderr is not None else getattr(sys.stderr, "buffer", sys.stderr)
    runs = [WorkerRun(argv=list(c)) for c in commands]
    procs: dict[int, tuple[int, subprocess.Popen, threading.Thread, bytearray, float]] = {}
    try:
        for w, cmd in enumerate(commands):
            p = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.PIPE)
            tail = bytearray()
            th = threading.Thread(target=_pump, args=(p.stderr, dst, tail), daemon=True)
            th.start()
            procs[p.pid] = (w, p, th, tail, time.perf_counter())
        while procs:
            for pid in list(procs):
                # wait4 instead of Popen.wait: it also returns the child's peak RSS.
                got, status, usage = os.wait4(pid, os.WNOHANG)
                if got == 0:
                    continue
                w, p, th, tail, t0 = procs.pop(pid)
                p.returncode = os.waitstatus_to_exitcode(status)
                th.join()
                p.stderr.close()
                r = runs[w]
                r.returncode, r.seconds = p.returncode, time.perf_counter() - t0
                r.max_rss_mb = usage.ru_maxrss / 1024   # Linux: KiB
                r.stderr_tail = tail.decode(errors="replace")
            if procs:
                time.sleep(poll_s)
    finally:
        live = [p for _, p, _, _, _ in procs.values()]
        for p in live:
            if p.returncode is None:
                p.terminate()
        deadline = time.monotonic() + 10.0
        for p in live:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    return runs


def _tail_lines(text: str, n: int = 15) -> str:
    lines = [ln for ln in text.replace("\r", "\n").split("\n") if ln.strip()]
    return "\n".join("    " + ln for ln in lines[-n:])


def plan_workers(suite: str, tasks: Sequence[str] | None, suites: dict[str, list[str]], n: int,
                 cost_of: Callable[[str], float] = task_cost) -> tuple[list[tuple[str, str]], list[list[str]]]:
    """-> ((suite, task) pairs in collect_suite's order, the workers' task lists (split_tasks))."""
    names = list(suites) if suite == "all" else [suite]
    todo = [(s, t) for s in names for t in suites[s] if tasks is None or t in tasks]
    uniq = list(dict.fromkeys(t for _, t in todo))
    return todo, split_tasks(uniq, [cost_of(t) for t in uniq], n)


def collect_parallel(args: argparse.Namespace, suites: dict[str, list[str]],
                     cost_of: Callable[[str], float] = task_cost,
                     python: Sequence[str] = (sys.executable, "-m", "envs.collect"),
                     env: dict | None = None) -> tuple[CollectSummary | None, list[str]]:
    """`--workers N > 1`: splits the requested tasks (split_tasks by `cost_of`) over N worker
    processes (`python -m envs.collect`), waits for all, and merges their summaries.
    -> (merged summary of the workers that finished, or None if none did; failure messages)."""
    import tempfile
    todo, parts = plan_workers(args.suite, args.tasks, suites, args.workers, cost_of)
    order = [os.path.join(args.out, s, task_file_name(t)) for s, t in todo]
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="collect_workers_") as tmp:
        jsons = [os.path.join(tmp, f"worker{w}.json") for w in range(len(parts))]
        cmds = [list(python) + worker_argv(args, part, js) for part, js in zip(parts, jsons)]
        runs = run_workers(cmds, env if env is not None else worker_environ(os.environ))
        done, failures = [], []
        for w, (part, js, r) in enumerate(zip(parts, jsons, runs)):
            print(f"collect: worker {w} ({len(part)} tasks) exit {r.returncode}, {r.seconds:.1f} s, "
                  f"peak RSS {r.max_rss_mb:.0f} MB", file=sys.stderr)
            j = None
            if r.returncode in (0, 1) and os.path.isfile(js):   # 1 = some task INCOMPLETE
                with open(js) as fh:
                    j = json.load(fh)
            if j is None:
                failures.append(f"worker {w} (tasks {', '.join(part)}) failed with exit code "
                                f"{r.returncode}; the end of its stderr:\n{_tail_lines(r.stderr_tail)}")
                continue
            for tm in j["timings"]:
                tm.update(worker_seconds=round(r.seconds, 2), worker_max_rss_mb=round(r.max_rss_mb, 1))
            done.append(j)
    if not done:
        return None, failures
    return merge_summaries(done, suite=args.suite, out_dir=args.out, order=order,
                           seconds=time.perf_counter() - t0), failures


def _check_args(args, suites: dict[str, list[str]]) -> str | None:
    """The first bad flag as a one-line message (before anything is compiled), else None."""
    if args.suite != "all" and args.suite not in suites:
        return f"--suite {args.suite!r}: no such suite; valid: {', '.join(suites)} or 'all'"
    known = [t for s in (suites if args.suite == "all" else [args.suite]) for t in suites[s]]
    unknown = [t for t in args.tasks or () if t not in known]
    if unknown:
        return f"--tasks: {', '.join(unknown)} not in suite {args.suite!r}; valid: {', '.join(known)}"
    for flag, value, ok, allowed in (
            ("--episodes", args.episodes, args.episodes >= 1, ">= 1"),
            ("--image-size", args.image_size, args.image_size >= 1, ">= 1"),
            ("--batch", args.batch, args.batch is None or 1 <= args.batch <= MAX_VMAP_ENVS,
             f"in [1, {MAX_VMAP_ENVS}]"),
            ("--segment", args.segment, args.segment >= 1, ">= 1"),
            ("--action-noise", args.action_noise, args.action_noise >= 0, ">= 0"),
            ("--workers", args.workers, args.workers >= 1, ">= 1")):
        if not ok:
            return f"{flag} {value}: must be {allowed}"
    return None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--suite", required=True, help="suite name or 'all'")
    p.add_argument("--episodes", type=int, default=50, help="successful demos per task")
    p.add_argument("--out", default="data/", help="output directory (files go to OUT/<suite>/)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--batch", type=int, default=None, help=f"vmapped slots (<= {MAX_VMAP_ENVS}; default {DEFAULT_SHARED_BATCH})")
    p.add_argument("--action-noise", type=float, default=0.01)
    p.add_argument("--segment", type=int, default=10)
    p.add_argument("--tasks", nargs="*", default=None, help="only these tasks")
    p.add_argument("--overwrite", action="store_true", help="recollect complete tasks too")
    p.add_argument("--no-shared", action="store_true", help="force the generic per-task path")
    p.add_argument("--summary-json", default=None, help="also write the summary here")
    p.add_argument("--workers", type=int, default=default_workers(),
                   help="worker processes the tasks are split over (default: min(2, cores) = "
                        f"{default_workers()}; 1 = collect in this process)")
    return p


def main(argv: Sequence[str] | None = None, *, make_env: Callable | None = None,
         suites: dict[str, list[str]] | None = None) -> int:
    """The CLI. make_env / suites default to `envs.make` / `envs.SUITES` (tests pass a toy env;
    the workers of --workers > 1 are `python -m envs.collect`, i.e. always the defaults)."""
    p = build_parser()
    args = p.parse_args(argv)
    if suites is None:
        import envs
        suites = envs.SUITES
    bad = _check_args(args, suites)
    if bad:  # one line, before anything is compiled
        print(f"collect: {bad}", file=sys.stderr)
        return 2
    if args.workers > 1 and len(plan_workers(args.suite, args.tasks, suites, args.workers)[1]) > 1:
        return _main_parallel(args, suites)
    summary = collect_suite(args.suite, args.episodes, args.out, seed=args.seed,
                            image_size=args.image_size, batch=args.batch,
                            action_noise=args.action_noise, tasks=args.tasks,
                            overwrite=args.overwrite, shared=False if args.no_shared else None,
                            segment=args.segment, make_env=make_env, suites=suites)
    print(format_summary(summary))
    if args.summary_json:
        with open(args.summary_json, "w") as fh:
            json.dump(summary.to_json(), fh, indent=1)
    return 0 if all(t.complete for t in summary.tasks) else 1


@contextlib.contextmanager
def terminate_on_sigterm():
    """SIGTERM raises SystemExit(143) in the main thread while inside, so that run_workers'
    cleanup terminates the children (Ctrl-C raises KeyboardInterrupt there already)."""
    def on_term(signum, frame):
        raise SystemExit(128 + signum)
    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _main_parallel(args: argparse.Namespace, suites: dict[str, list[str]]) -> int:
    """--workers > 1. Exit code: 0 all complete, 1 some task INCOMPLETE (as single-process), 2 a
    worker failed (then no --summary-json is written: the collection is not whole)."""
    try:
        with terminate_on_sigterm():
            summary, failures = collect_parallel(args, suites)
    except KeyboardInterrupt:
        print("collect: interrupted; the workers were terminated", file=sys.stderr)
        return 130
    if summary is not None:
        print(format_summary(summary))
    for msg in failures:
        print(f"collect: {msg}", file=sys.stderr)
    if failures:
        print("collect: the files the other workers wrote are complete; a rerun skips them",
              file=sys.stderr)
        return 2
    if args.summary_json:
        with open(args.summary_json, "w") as fh:
            json.dump(summary.to_json(), fh, indent=1)
    return 0 if all(t.complete for t in summary.tasks) else 1


if __name__ == "__main__":
    # Only effective before JAX initializes, i.e. when run as a script; a library caller sets it
    # itself (tests/conftest.py).
    from envs.xla import set_mjx_flag
    set_mjx_flag()
    sys.exit(main())
