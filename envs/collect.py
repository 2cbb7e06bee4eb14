"""Demonstration rollouts: jitted, vmapped scripted-expert episodes (SPEC §4-5), returned as
records. This module steps physics and renders; it writes no files. The data layer's driver
(`leevla_jax/data/collection.py`, CLI `python -m leevla_jax.data.collect`) decides which tasks
need demos, calls `rollout_group` and writes what it returns as LIBERO-layout HDF5.

Continuous rollout with slot recycling. B slots (default 64; never more than `envs.batching.MAX_VMAP`
= 128 envs in one vmapped MJX call, SPEC §9 — and 128 slots of the full goal rollout hung here,
see docs/DATA.md) are stepped in segments of `segment` control steps: one jitted `jax.lax.scan`
over steps of a `jax.vmap` over slots; each step is `a = clip(expert_action(state, key) +
N(0, action_noise²) on dims 0–2, −1, 1)` then `step`. Between segments the host copies the
records out; a slot whose episode succeeded, failed (reached its task's `max_steps`) or is no
longer needed gets a new attempt: a vmapped reset of the fresh slots merged per slot
(`jnp.where`) into the batch state. So the batch never waits for its slowest episode.

Two paths:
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
on).

Which episodes are kept: the first `episodes` successful attempts of each task in attempt order —
an unbiased sample of the initial-state distribution (a task is done when it has that many
successes and no earlier attempt is still running). New attempts are launched for a task while
its running attempts are fewer than 1.25 × its remaining deficit, so the tail costs little; at
most `max_attempts_factor × episodes` attempts per task (then fewer episodes come back and the
driver flags the task INCOMPLETE).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import time
from collections.abc import Callable, Iterator, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.batching import MAX_VMAP, stack_trees
from envs.tasks import task_key_id

DEFAULT_SHARED_BATCH = 64  # measured: 128 slots of the full goal rollout hung (futex waits)
_SHARED_API = (
    "params",
    "reset_with",
    "step_with",
    "expert_action_with",
    "data_from_qpos",
    "render",
)


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """episodes: successful demos per task; batch: slots (None: `default_batch`); segment: control
    steps per jitted scan between slot recycling; action_noise: std of the Gaussian added to the
    expert's position dims 0–2 (action units: 1 = 5 cm; 0.01 = 0.5 mm per step: the
    grasp experts kept 16/16 at 0.01 and 0.0 but only ~1/40 at 0.05, whose 2.5 mm jitter per
    step defeats their 5 mm phase tolerances). The rotation dims 3–5 get no noise: the experts
    hold a fixed orientation, so noise there is pure label noise the policy cannot learn (with
    it, 1.0 of a trained mini policy's L_action of 1.32 was those three dims). They are not
    constant: the experts' small corrective rotations (raw |a| < 0.02) remain, and the q01/q99
    normalization (SPEC §5) stretches them to [-1, 1] (docs/RESULTS.md, session 13, section 2).
    dart_noise: std of a DART perturbation (Laskey et al. 2017) of the position dims 0–2 that is
    executed but not recorded: the demo's `actions` stay the expert's labels (with action_noise)
    at the states the perturbed execution visits, so the policy sees how the expert corrects
    drift; the executed actions come back as `executed_actions`. Applied only in the expert's
    coarse phases (waypoint tol in [DART_MIN_TOL, DART_MAX_TOL): approach, lift, carry, retreat),
    never in the fine ones (the last descent onto a grasp / place, closing, opening), whose
    5–8 mm tolerances the expert would otherwise rarely meet. 0 (default): executed = recorded.
    max_attempts_factor: attempts
    per task are bounded by ceil(factor × episodes); render_chunk: frames per vmapped render call
    (shared path)."""

    episodes: int = 50
    seed: int = 0
    batch: int | None = None
    segment: int = 10
    action_noise: float = 0.01
    dart_noise: float = 0.0
    max_attempts_factor: float = 4.0
    render_chunk: int = 128


def task_key(seed: int, task: str) -> jax.Array:
    """A per-task key that does not depend on the task's position in a suite."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), task_key_id(task))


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
    a = (
        expert + action_noise * mask * jax.random.normal(k_noise, (7,))
        if action_noise > 0
        else expert
    )
    return jnp.clip(a, -1.0, 1.0).astype(jnp.float32)


# Waypoint tolerances (m) of the phases a DART perturbation is applied in: >= 1 cm (approach,
# lift, carry, retreat); the timed phases (close, open) have tol 1.0 and are excluded.
DART_MIN_TOL, DART_MAX_TOL = 0.0099, 0.5


def dart_action(
    label: jax.Array, k_noise: jax.Array, dart_noise: float, phase_tol: jax.Array
) -> jax.Array:
    """The executed action [7]: clip(label + N(0, dart_noise²) on dims 0–2, −1, 1) in a coarse
    expert phase (`phase_tol` in [DART_MIN_TOL, DART_MAX_TOL)), else `label` itself. The key is
    folded from the label's noise key, so dart_noise = 0 leaves every earlier key unchanged."""
    coarse = (phase_tol >= DART_MIN_TOL) & (phase_tol < DART_MAX_TOL)
    eps = dart_noise * jax.random.normal(jax.random.fold_in(k_noise, 1), (3,))
    pos = jnp.where(coarse, jnp.clip(label[:3] + eps, -1.0, 1.0), label[:3])
    return jnp.concatenate([pos, label[3:]]).astype(jnp.float32)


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


def scene_fingerprint(env) -> str:
    """Tasks whose envs share this string share one compiled rollout (same model arrays)."""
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
    reset: Callable  # (params [B], keys [B]) -> states
    segment: Callable  # (params, states, keys) -> (states, keys, records [B, S, ...])
    render: Callable | None  # qpos [R, nq] -> (agentview u8[R,H,W,3], eye_in_hand u8[R,H,W,3])
    shared: bool
    segment_len: int
    merge: Callable = None  # (mask [B], fresh, old) -> per-slot select (slot recycling)
    # Host-side timings (seconds): first calls include compilation.
    timings: dict = dataclasses.field(
        default_factory=lambda: {
            "reset_first_s": None,
            "segment_first_s": None,
            "render_first_s": None,
            "segment_s": 0.0,
            "segment_calls": 0,
            "env_steps": 0,
            "render_s": 0.0,
            "render_calls": 0,
            "frames_rendered": 0,
        }
    )


def make_rollout_fns(
    env,
    *,
    segment: int,
    action_noise: float,
    joint_adr: np.ndarray,
    shared: bool,
    render_env=None,
    dart_noise: float = 0.0,
) -> RolloutFns:
    """Builds the jitted functions (module docstring). records per step:
    proprio f32[8], joint_states f32[J], states f32[1+nq+nv], actions f32[7] (the label),
    success bool (after the action), plus qpos f32[nq] (shared path) or agentview_rgb /
    eye_in_hand_rgb (generic), and executed_actions f32[7] when dart_noise > 0."""
    joint_adr = jnp.asarray(joint_adr)
    if dart_noise > 0 and not shared and not hasattr(getattr(env, "params", None), "wp_tol"):
        raise ValueError(
            f"dart_noise needs the expert's phase tolerances (env.params.wp_tol); "
            f"{type(env).__name__} has none"
        )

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
        executed = action
        if dart_noise > 0:
            wp_tol = (params if shared else env.params).wp_tol
            executed = dart_action(action, k_noise, dart_noise, wp_tol[state.info["phase"]])
        d = state.data
        rec = {
            "proprio": state.obs["proprio"].astype(jnp.float32),
            "joint_states": d.qpos[joint_adr].astype(jnp.float32),
            "states": jnp.concatenate([jnp.reshape(d.time, (1,)), d.qpos, d.qvel]).astype(
                jnp.float32
            ),
            "actions": action,
        }
        if shared:
            rec["qpos"] = d.qpos
        else:
            rec["agentview_rgb"] = state.obs["agentview_rgb"]
            rec["eye_in_hand_rgb"] = state.obs["eye_in_hand_rgb"]
        if dart_noise > 0:
            rec["executed_actions"] = executed
        nxt = step_fn(params, state, executed)
        rec["success"] = jnp.asarray(nxt.info["success"], bool)
        return (nxt, key), rec

    def segment_one(params, state, key):
        (state, key), rec = jax.lax.scan(
            lambda c, x: one_step(params, c, x), (state, key), None, length=segment
        )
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

    return RolloutFns(
        reset=jax.jit(jax.vmap(reset_one)),
        segment=jax.jit(jax.vmap(segment_one)),
        render=render,
        shared=shared,
        segment_len=segment,
        merge=jax.jit(merge),
    )


class _Scheduler:
    """Slot bookkeeping of the continuous rollout (module docstring): which (task, attempt) each
    of the B slots runs, its step count, the outcome of every attempt, and the records of the
    attempts that may still be kept. Pure host-side Python; deterministic."""

    def __init__(self, n_tasks: int, batch: int, need: list[int], budget: int, horizons: list[int]):
        self.B, self.need, self.budget, self.horizons = batch, list(need), budget, horizons
        self.task = np.full(batch, -1, np.int64)  # -1 = idle slot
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
            if not self.done[t] and (
                self.kept(t) or (self.next_attempt[t] >= self.budget and self.running(t) == 0)
            ):
                self.done[t] = True
                for i in np.flatnonzero(self.task == t):  # still running but never needed
                    del self.records[(t, int(self.attempt[i]))]
                    self.task[i] = self.attempt[i] = -1

    def finished(self) -> bool:
        return all(self.done)


def run_scheduler(
    fns: RolloutFns,
    params_all,
    sched: _Scheduler,
    *,
    seed: int,
    task_names: list[str],
    progress=None,
) -> None:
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
            rk = [
                replay_key(seed, task_names[sched.task[i]], int(sched.attempt[i]))
                if i in fresh
                else (jax.random.PRNGKey(0), jax.random.PRNGKey(0))
                for i in range(B)
            ]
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
            tm["segment_first_s"] = dt  # compile + one segment; excluded from the rates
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
            progress.set_postfix_str(
                ", ".join(
                    f"{task_names[t][:16]} {reported[t]}/{sched.need[t]}"
                    for t in range(len(task_names))
                    if not sched.done[t]
                )[:120]
            )


def render_records(fns: RolloutFns, recs: list[dict], chunk: int) -> None:
    """Shared path: fills rec["agentview_rgb"] / rec["eye_in_hand_rgb"] from rec["qpos"] in
    fixed-size vmapped calls (the last one padded), so the render function compiles once."""
    qpos = np.concatenate([r["qpos"] for r in recs])
    n = len(qpos)
    views = ([], [])
    for s in range(0, n, chunk):
        q = qpos[s : s + chunk]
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
        views[0].append(a[: chunk - pad])
        views[1].append(w[: chunk - pad])
    agent, wrist = np.concatenate(views[0]), np.concatenate(views[1])
    pos = 0
    for r in recs:
        L = len(r["qpos"])
        r["agentview_rgb"], r["eye_in_hand_rgb"] = agent[pos : pos + L], wrist[pos : pos + L]
        pos += L


def default_batch(episodes: int, shared: bool) -> int:
    """Slots: 64 on the shared path (a 128-slot rollout of the goal scene deadlocked on this CPU in
    JAX's batched LAPACK kernels, SPEC §9; 64 ran), else ~1.25 × episodes rounded up to 8, <= 64."""
    if shared:
        return DEFAULT_SHARED_BATCH
    return int(min(DEFAULT_SHARED_BATCH, max(8, math.ceil(episodes * 1.25 / 8) * 8)))


@dataclasses.dataclass
class TaskEpisodes:
    """One task's outcome in a rollout group. records: the kept episodes in attempt order, each a
    dict of per-frame arrays: proprio f32[T,8], joint_states f32[T,J], states f32[T,1+nq+nv]
    (time, qpos, qvel), actions f32[T,7] (the label: the expert's action with action_noise; the
    executed one unless dart_noise > 0, then also executed_actions f32[T,7]), agentview_rgb /
    eye_in_hand_rgb u8[T,H,W,3] (and qpos f32[T,nq] on the shared path); kept: their attempt
    numbers (`replay_key`); attempts: launched (including those stopped as unneeded);
    successes / failures: settled episodes; rollout_seconds: this task's share of the group's
    rollout time, split by attempts."""

    task: str
    records: list[dict]
    kept: list[int]
    attempts: int
    successes: int
    failures: int
    rollout_seconds: float


def rollout_group(
    task_envs: Sequence,
    names: Sequence[str],
    cfg: CollectConfig,
    *,
    progress=None,
    phys_env=None,
    render_env=None,
    shared: bool = False,
) -> tuple[Iterator[TaskEpisodes], dict]:
    """Runs the rollout of `task_envs` (the tasks `names` of ONE scene if shared, else a single
    task) until every task has `cfg.episodes` successes or its attempt budget is spent.
    -> (one TaskEpisodes per task, in order: on the shared path each task's frames are rendered
    when it is reached, so at most one task's images are in memory; host timings
    (RolloutFns.timings + first_round_s, batch, rollout_s; the render entries grow as the
    iterator is consumed))."""
    env0 = phys_env if phys_env is not None else task_envs[0]
    batch = cfg.batch or default_batch(cfg.episodes * len(task_envs), shared)
    if not 1 <= batch <= MAX_VMAP:
        raise ValueError(f"batch must be in [1, {MAX_VMAP}] (SPEC §9), got {batch}")
    fns = make_rollout_fns(
        env0,
        segment=cfg.segment,
        action_noise=cfg.action_noise,
        dart_noise=cfg.dart_noise,
        joint_adr=arm_qpos_adr(env0),
        shared=shared,
        render_env=render_env,
    )
    params_all = (
        stack_trees([e.params for e in task_envs])
        if shared
        else jnp.zeros((len(task_envs),), jnp.int32)
    )
    sched = _Scheduler(
        len(task_envs),
        batch,
        [cfg.episodes] * len(task_envs),
        math.ceil(cfg.max_attempts_factor * cfg.episodes),
        [int(e.max_steps) for e in task_envs],
    )
    t0 = time.perf_counter()
    run_scheduler(fns, params_all, sched, seed=cfg.seed, task_names=list(names), progress=progress)
    rollout_s = time.perf_counter() - t0
    tm = fns.timings
    tm["first_round_s"] = (tm["reset_first_s"] or 0.0) + (tm["segment_first_s"] or 0.0)
    tm["batch"] = batch
    tm["rollout_s"] = rollout_s
    total_attempts = max(sum(sched.next_attempt), 1)

    def episodes() -> Iterator[TaskEpisodes]:
        for t, name in enumerate(names):
            keep = (
                sched.kept(t)
                or sorted(a for a, v in sched.outcome[t].items() if v >= 0)[: cfg.episodes]
            )
            recs = []
            for a in keep:
                parts = sched.records.pop((t, a))
                rec = {k: np.concatenate([b[k] for b in parts]) for k in parts[0]}
                assert len(rec["actions"]) == sched.outcome[t][a] + 1
                recs.append(rec)
            if shared and recs:
                render_records(fns, recs, cfg.render_chunk)
            attempts = sched.next_attempt[t]
            yield TaskEpisodes(
                task=name,
                records=recs,
                kept=list(keep),
                attempts=attempts,
                successes=sched.successes(t),
                failures=sum(v < 0 for v in sched.outcome[t].values()),
                rollout_seconds=rollout_s * attempts / total_attempts,
            )

    return episodes(), tm
