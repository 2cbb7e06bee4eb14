"""Closed-loop rollouts: the jitted evaluators and the plain Python-loop one (SPEC §7).

All run the same `Controller` (the learned policy or the scripted expert) through the same env
functions, so on the same initial states they give the same per-episode outcomes up to the
last-bit rounding of two compiled programs (contact-rich physics and a policy reading u8 pixels
can amplify it: docs/EVALUATION.md, "Slot recycling"). An episode
ends after the control step at which its success latches, its simulation diverges, or it has run
its own limit (wait_steps + the task's max_steps); its outcome is success, success_step (in its
own control steps), diverged and final_qpos of that step.

Jitted, recycling (`rollout_queue`, what the evaluator runs): a `lax.while_loop` over global
control steps, vmapped over B <= 128 slots (SPEC §9) that may hold episodes of different tasks of
the same scene (task parameters are a per-episode pytree). A slot whose episode has ended gets
the next pending episode of the queue (a vmapped `reset_with` under `lax.cond`, merged per slot
with `jnp.where`, as envs/collect.py does between its segments); the loop ends when the queue is
empty and every slot is done, so the batch never runs to the horizon of its slowest task.
Episodes are loaded only at global steps that are multiples of the query interval k: then every
active slot's policy step (global step − start − wait_steps) is a multiple of k at the same
global steps, and the controller (rendering both cameras + the model, the expensive part) is
called once per k global steps for all slots together, as in one batch. A freed slot idles (its
outputs masked) until the next multiple of k.

The queue can film its first episodes (`record`: the evaluator puts the video episodes first).

Jitted, one batch (`rollout_batch`, the reference, and videos that do not fit in the slots): one `lax.scan` over the
longest horizon of its episodes; an episode's outcome is taken at its end, later steps are
ignored. Python loop: one episode at a time, one jitted controller call per chunk and one jitted
env step per control step, as LIBERO's client does; it stops at the episode's end.

Act keys: a query at an episode's own control step t gets `fold_in(act_key, t)` for that
episode (`Controller.act` takes one key per episode), whichever slot it runs in and whenever it
was loaded, in all three evaluators; so even a stochastic controller gives the same outcome.
Both built-in controllers are deterministic.

Chunk execution (protocol.py): by default the whole chunk of T actions is executed before the
next query. `replan_every = k` queries every k <= T steps and executes the newest chunk's
actions; `temporal_ensemble = m` executes ACT's temporal ensemble: at policy step s the action is
sum_i w_i a_i[s] / sum_i w_i over the chunks a_i predicted so far that cover s, ordered oldest
first, w_i = exp(-m i). The jitted rollouts keep a fixed ring buffer per slot of the last
ceil(T / k) chunks and the policy step each was predicted at (older chunks no longer cover the
current step), cleared when the slot gets a new episode; the Python loop keeps a plain list of
(step, chunk) predictions, as ACT's client does.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax.data.normalize import NormStats, normalize_proprio, unnormalize_actions
from leevla_jax.evaluation.protocol import DUMMY_ACTION, query_interval


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """act(task_params[B], state[B], tokens i32[B, M], token_mask bool[B, M], keys[B]) -> raw env
    actions f32[B, chunk, 7]; batched, jittable; keys: one per episode (module docstring). By
    default the whole chunk is executed before the next call (see the module docstring for
    re-querying and temporal ensembling)."""

    chunk: int
    act: Callable[..., jax.Array]
    name: str = "controller"
    # instructions -> (tokens i32[B, M], mask bool[B, M]); None: byte-level (the expert ignores
    # them). A policy passes its own tokenizer's (a pretrained backbone's tokenizer.json).
    tokenize: Callable | None = None


def render_views(env, data):
    """Both cameras of a batch of mjx.Data -> (agentview u8[B,H,W,3], eye_in_hand u8[B,H,W,3])."""
    one = lambda d, cam: env.render(d, cam)[0]
    return (
        jax.vmap(lambda d: one(d, "agentview"))(data),
        jax.vmap(lambda d: one(d, "eye_in_hand"))(data),
    )


def policy_controller(env, policy, params, stats: NormStats) -> Controller:
    """The learned policy: render, normalize proprio, predict a normalized chunk, un-normalize."""

    def act(task_params, state, tokens, token_mask, keys):
        del task_params, keys  # the policy is deterministic and reads the task from the tokens
        agentview, wrist = render_views(env, state.data)
        proprio = normalize_proprio(state.obs["proprio"], stats)
        actions = policy.apply_tokens(params, agentview, wrist, proprio, tokens, token_mask)
        return unnormalize_actions(actions, stats)

    return Controller(policy.cfg.chunk, act, "policy", policy.token_table)


def expert_controller(env) -> Controller:
    """The scripted expert (no noise), queried every step (chunk 1): it is closed-loop by design."""

    def act(task_params, state, tokens, token_mask, keys):
        del tokens, token_mask
        return jax.vmap(lambda p, s, k: env.expert_action_with(p, s, k, 0.0))(
            task_params, state, keys
        )[:, None]

    return Controller(1, act, "expert")


def buffer_slots(
    chunk: int, replan_every: int | None = None, temporal_ensemble: float | None = None
) -> int:
    """Chunks the rollout keeps: 1 (the newest) without ensembling, else ceil(T / k): a chunk
    predicted k·ceil(T/k) >= T steps ago no longer covers the current step."""
    k = query_interval(chunk, replan_every, temporal_ensemble)
    return 1 if temporal_ensemble is None else -(-chunk // k)


def empty_buffer(batch: int, slots: int, chunk: int):
    """(chunks f32[B, n, T, 7], starts i32[B, n]): no chunk yet (a start of -T covers no step
    >= 0). Each of the B episodes has its own ring of n chunks."""
    return (
        jnp.zeros((batch, slots, chunk, 7), jnp.float32),
        jnp.full((batch, slots), -chunk, jnp.int32),
    )


def clear_buffer(buffer, mask):
    """Forget the chunks of the episodes where mask bool[B] holds (a slot got a new episode)."""
    chunks, starts = buffer
    return chunks, jnp.where(mask[:, None], -chunks.shape[2], starts)


def push_chunk(buffer, new, step, replan_every: int, mask=None):
    """Store the chunk f32[B, T, 7] predicted at policy step `step` (i32[B] or a scalar; a
    multiple of k) in ring slot (step // k) % n of each episode, over its oldest one; only where
    mask bool[B] holds (None: every episode)."""
    chunks, starts = buffer
    batch, n = starts.shape
    step = jnp.broadcast_to(jnp.asarray(step, jnp.int32), (batch,))
    hit = jnp.arange(n)[None, :] == ((step // replan_every) % n)[:, None]  # [B, n]
    if mask is not None:
        hit = hit & mask[:, None]
    chunks = jnp.where(hit[:, :, None, None], new.astype(jnp.float32)[:, None], chunks)
    return chunks, jnp.where(hit, step[:, None], starts)


def buffer_action(buffer, step, temporal_ensemble: float | None = None):
    """The action f32[B, 7] executed at policy step `step` (i32[B] or a scalar, >= each
    episode's newest start): the newest chunk's, or ACT's exp(-m·i)-weighted mean (i = 0 oldest)
    over the chunks covering `step`."""
    chunks, starts = buffer
    batch, n, length = chunks.shape[:3]
    age = jnp.broadcast_to(jnp.asarray(step, jnp.int32), (batch,))[:, None] - starts  # [B, n]
    picked = jnp.take_along_axis(chunks, jnp.clip(age, 0, length - 1)[:, :, None, None], axis=2)[
        :, :, 0
    ]  # [B, n, 7]
    if temporal_ensemble is None:
        return jnp.take_along_axis(picked, jnp.argmax(starts, axis=1)[:, None, None], axis=1)[:, 0]
    covers = (age >= 0) & (age < length)  # [B, n]
    rank = jnp.sum(covers[:, None, :] & (starts[:, None, :] < starts[:, :, None]), axis=2)
    w = jnp.where(covers, jnp.exp(-float(temporal_ensemble) * rank.astype(jnp.float32)), 0.0)
    return jnp.einsum("bn,bnd->bd", w / jnp.sum(w, axis=1, keepdims=True), picked)


def episode_keys(act_key, local_steps):
    """One act key per episode [B]: fold_in(act_key, the episode's own control step)."""
    return jax.vmap(jax.random.fold_in, (None, 0))(act_key, local_steps)


def _merge(mask, fresh, old):
    """Per slot: the `fresh` pytree where mask bool[B] holds, else `old` (as envs/collect.py)."""
    pick = lambda f, o: jnp.where(jnp.reshape(mask, mask.shape + (1,) * (f.ndim - 1)), f, o)
    return jax.tree_util.tree_map(pick, fresh, old)


def _take(tree, index):
    return jax.tree_util.tree_map(lambda x: x[index], tree)


@functools.partial(
    jax.jit,
    static_argnames=(
        "env",
        "controller",
        "batch",
        "wait_steps",
        "replan_every",
        "temporal_ensemble",
        "record",
        "record_steps",
    ),
)
def rollout_queue(
    env,
    controller: Controller,
    task_params,
    reset_keys,
    tokens,
    token_mask,
    limits,
    act_key,
    *,
    batch: int,
    wait_steps: int,
    replan_every: int | None = None,
    temporal_ensemble: float | None = None,
    record: int = 0,
    record_steps: int = 0,
):
    """Run a queue of N episodes through `batch` <= N recycled slots (module docstring).

    task_params: TaskParams pytree with leading axis N; reset_keys: [N] keys; tokens/token_mask:
    [N, M]; limits: i32[N] = wait_steps + the task's max_steps. Episodes are loaded in queue
    order. Returns {"success": bool[N], "success_step": i32[N] (the episode's control step at
    which success latched, -1 if none), "diverged": bool[N], "final_qpos": f32[N, nq]} (each at
    the episode's end), plus "steps": i32, the global control steps the loop ran.

    record > 0 (<= batch) also films the first `record` episodes of the queue (videos without a
    second rollout: they start in slots 0..record-1 at step 0): "frames": u8[record_steps,
    record, H, W, 3], the agentview after each of their steps, and "frame_count": i32[record],
    the steps each ran (its frames past that are zeros). record_steps must be >= their limits.
    """
    n = reset_keys.shape[0]
    if not 1 <= batch <= n:
        raise ValueError(
            f"rollout_queue: batch must be in [1, {n}] (the queue length), got {batch}"
        )
    if not 0 <= record <= batch or (record and record_steps < 1):
        raise ValueError(
            f"rollout_queue: record must be in [0, {batch}] (the slots) with "
            f"record_steps >= 1, got record={record}, record_steps={record_steps}"
        )
    k = query_interval(controller.chunk, replan_every, temporal_ensemble)
    first = jnp.arange(batch)
    state = jax.vmap(env.reset_with)(_take(task_params, first), reset_keys[:batch])
    results = {
        "success": jnp.zeros(n, bool),
        "success_step": jnp.full(n, -1, jnp.int32),
        "diverged": jnp.zeros(n, bool),
        "final_qpos": jnp.zeros((n,) + state.data.qpos.shape[1:], state.data.qpos.dtype),
    }
    slot = {
        "episode": first,
        "t": jnp.zeros(batch, jnp.int32),
        "active": jnp.ones(batch, bool),
        "success": jnp.zeros(batch, bool),
        "success_step": jnp.full(batch, -1, jnp.int32),
    }
    buffer = empty_buffer(
        batch, buffer_slots(controller.chunk, replan_every, temporal_ensemble), controller.chunk
    )
    film = {}
    if record:
        frame = jax.eval_shape(lambda d: render_views(env, d)[0], _take(state.data, first[:record]))
        film = {
            "frames": jnp.zeros((record_steps,) + frame.shape, frame.dtype),
            "frame_count": jnp.zeros(record, jnp.int32),
        }

    def film_step(g, film, slot, state):
        """Slot j < record still running queue episode j (its first): store its frame at g."""
        on = slot["active"][:record] & (slot["episode"][:record] == jnp.arange(record))

        def store():
            views = render_views(env, _take(state.data, jnp.arange(record)))[0]
            frames = (
                film["frames"]
                .at[g]
                .set(jnp.where(on[:, None, None, None], views, film["frames"][g]), mode="drop")
            )
            return {"frames": frames, "frame_count": film["frame_count"] + on}

        return jax.lax.cond(jnp.any(on), store, lambda: film)

    def load(g, pending, slot, state, buffer):
        """Free slots take the next pending episodes in slot order, at multiples of k only."""
        free = ~slot["active"]
        new = pending + jnp.cumsum(free) - 1
        fill = free & (new < n) & (g % k == 0)
        episode = jnp.where(fill, new, slot["episode"])
        state = jax.lax.cond(
            jnp.any(fill),
            lambda: _merge(
                fill,
                jax.vmap(env.reset_with)(_take(task_params, episode), reset_keys[episode]),
                state,
            ),
            lambda: state,
        )
        slot = {
            "episode": episode,
            "t": jnp.where(fill, 0, slot["t"]),
            "active": slot["active"] | fill,
            "success": slot["success"] & ~fill,
            "success_step": jnp.where(fill, -1, slot["success_step"]),
        }
        return pending + jnp.sum(fill), slot, state, clear_buffer(buffer, fill)

    def body(carry):
        g, pending, slot, state, buffer, results, film = carry
        pending, slot, state, buffer = load(g, pending, slot, state, buffer)
        ep, t, active = slot["episode"], slot["t"], slot["active"]
        params = _take(task_params, ep)
        s = t - wait_steps  # policy step of each slot; s % k == 0 at the same g for all (loading)
        ask = active & (s >= 0) & (s % k == 0)
        buffer = jax.lax.cond(
            jnp.any(ask),
            lambda: push_chunk(
                buffer,
                controller.act(params, state, tokens[ep], token_mask[ep], episode_keys(act_key, t)),
                s,
                k,
                ask,
            ),
            lambda: buffer,
        )
        action = jnp.where(
            ((s < 0) | ~active)[:, None],
            jnp.asarray(DUMMY_ACTION),
            buffer_action(buffer, s, temporal_ensemble),
        )
        state = jax.vmap(env.step_with)(params, state, action)
        # An active slot has t < its limit, so a success now counts (as in rollout_batch).
        now = active & state.info["success"] & ~slot["success"]
        success, success_step = slot["success"] | now, jnp.where(now, t, slot["success_step"])
        if record:  # before the slot's state is updated below: `active` is this step's
            film = film_step(g, film, slot, state)
        t = t + active
        end = active & (success | state.info["diverged"] | (t >= limits[ep]))
        out = jnp.where(end, ep, n)  # index n: dropped (slot still running, or idle)
        results = {
            "success": results["success"].at[out].set(success, mode="drop"),
            "success_step": results["success_step"].at[out].set(success_step, mode="drop"),
            "diverged": results["diverged"].at[out].set(state.info["diverged"], mode="drop"),
            "final_qpos": results["final_qpos"].at[out].set(state.data.qpos, mode="drop"),
        }
        slot = {
            "episode": ep,
            "t": t,
            "active": active & ~end,
            "success": success,
            "success_step": success_step,
        }
        return g + 1, pending, slot, state, buffer, results, film

    def running(carry):
        _, pending, slot = carry[:3]
        return (pending < n) | jnp.any(slot["active"])

    g, *_, results, film = jax.lax.while_loop(
        running, body, (jnp.int32(0), jnp.int32(batch), slot, state, buffer, results, film)
    )
    return {**results, **film, "steps": g}


@functools.partial(
    jax.jit,
    static_argnames=(
        "env",
        "controller",
        "horizon",
        "wait_steps",
        "record",
        "replan_every",
        "temporal_ensemble",
    ),
)
def rollout_batch(
    env,
    controller: Controller,
    task_params,
    reset_keys,
    tokens,
    token_mask,
    limits,
    act_key,
    *,
    horizon: int,
    wait_steps: int,
    record: int = 0,
    replan_every: int | None = None,
    temporal_ensemble: float | None = None,
):
    """Run B episodes in closed loop for `horizon` control steps (>= their limits).

    task_params: TaskParams pytree with leading axis B; reset_keys: [B] keys; tokens/token_mask:
    [B, M]; limits: i32[B] = wait_steps + the task's max_steps. replan_every / temporal_ensemble:
    the chunk execution (module docstring; None: the whole chunk). Returns the fields of
    `rollout_queue` (each at the episode's end, or at `horizon` if that comes first; no "steps")
    and, when record > 0, "frames": u8[horizon, record, H, W, 3] (agentview of the first
    `record` episodes after each step, the steps after an episode's end included).
    """
    batch = reset_keys.shape[0]
    k = query_interval(controller.chunk, replan_every, temporal_ensemble)
    slots = buffer_slots(controller.chunk, replan_every, temporal_ensemble)
    state = jax.vmap(env.reset_with)(task_params, reset_keys)
    buffer = empty_buffer(batch, slots, controller.chunk)

    def body(carry, t):
        state, buffer, ended, success, success_step, diverged, final_qpos = carry
        s = t - wait_steps  # policy step
        need = (s >= 0) & (s % k == 0)
        keys = episode_keys(act_key, jnp.full(batch, t, jnp.int32))
        buffer = jax.lax.cond(
            need,
            lambda: push_chunk(
                buffer, controller.act(task_params, state, tokens, token_mask, keys), s, k
            ),
            lambda: buffer,
        )
        action = jnp.where(
            s < 0, jnp.asarray(DUMMY_ACTION), buffer_action(buffer, s, temporal_ensemble)
        )
        state = jax.vmap(env.step_with)(task_params, state, action)
        now = ~ended & state.info["success"]  # ~ended: not yet successful, within the limit
        success_step = jnp.where(now, t, success_step)
        success = success | now
        end = ~ended & (success | state.info["diverged"] | (t + 1 >= limits))
        diverged = jnp.where(end, state.info["diverged"], diverged)
        final_qpos = jnp.where(end[:, None], state.data.qpos, final_qpos)
        frames = (
            render_views(env, jax.tree_util.tree_map(lambda x: x[:record], state.data))[0]
            if record
            else None
        )
        return (state, buffer, ended | end, success, success_step, diverged, final_qpos), frames

    init = (
        state,
        buffer,
        jnp.zeros(batch, bool),
        jnp.zeros(batch, bool),
        jnp.full(batch, -1, jnp.int32),
        jnp.zeros(batch, bool),
        state.data.qpos,
    )
    (state, _, ended, success, success_step, diverged, final_qpos), frames = jax.lax.scan(
        body, init, jnp.arange(horizon)
    )
    out = {
        "success": success,
        "success_step": success_step,
        "diverged": jnp.where(ended, diverged, state.info["diverged"]),
        "final_qpos": jnp.where(ended[:, None], final_qpos, state.data.qpos),
    }
    if record:
        out["frames"] = frames
    return out


def rollout_python_loop(
    env,
    controller: Controller,
    task_params,
    reset_key,
    tokens,
    token_mask,
    limit: int,
    act_key,
    *,
    wait_steps: int,
    horizon: int | None = None,
    replan_every: int | None = None,
    temporal_ensemble: float | None = None,
    observe: Callable[[int, jax.Array, Any], None] | None = None,
) -> dict:
    """One episode, one jitted call per control step (the LIBERO-client way), until its end
    (module docstring) or `horizon` steps (None: its limit). Unbatched params, key and tokens
    [M]; returns the same fields as rollout_batch for one episode and "steps", the control
    steps it ran. `observe(t, action [7], state)`, when given, is called after every step with
    the action executed and the state it led to (analysis hooks, e.g. grasp traces)."""
    jitted = _python_loop_fns(env, controller)
    k = query_interval(controller.chunk, replan_every, temporal_ensemble)
    add = lambda x: jnp.asarray(x)[None]
    state = jitted["reset"](task_params, reset_key)
    predictions = []  # (policy step of the query, chunk [T, 7]), oldest first
    success, success_step = False, -1
    for t in range(limit if horizon is None else min(horizon, limit)):
        s = t - wait_steps
        if s < 0:
            action = jnp.asarray(DUMMY_ACTION)
        else:
            if s % k == 0:
                chunk = jitted["act"](
                    task_params,
                    state,
                    add(tokens),
                    add(token_mask),
                    jax.random.fold_in(act_key, t)[None],
                )[0]
                predictions.append((s, chunk))
            predictions = [(q, c) for q, c in predictions if s - q < controller.chunk]
            if temporal_ensemble is None:
                q, c = predictions[-1]
                action = c[s - q]
            else:
                action = ensemble_reference(
                    [np.asarray(c[s - q]) for q, c in predictions], temporal_ensemble
                )
        state = jitted["step"](task_params, state, action)
        if observe is not None:
            observe(t, action, state)
        if bool(state.info["success"]):
            success, success_step = True, t
        if success or bool(state.info["diverged"]):
            break
    return {
        "success": success,
        "success_step": success_step,
        "diverged": bool(state.info["diverged"]),
        "final_qpos": np.asarray(state.data.qpos),
        "steps": t + 1,
    }


def ensemble_reference(actions: list[np.ndarray], m: float) -> np.ndarray:
    """ACT's temporal ensemble of the actions [7] that the chunks covering a step predicted for
    it, oldest first: weights exp(-m * i), normalized."""
    w = np.exp(-float(m) * np.arange(len(actions)))
    return np.tensordot(w / w.sum(), np.stack(actions).astype(np.float64), axes=1).astype(
        np.float32
    )


def _python_loop_fns(env, controller):
    return {**_env_fns(env), "act": _act_fn(controller)}


@functools.lru_cache(maxsize=16)
def _env_fns(env):  # per env, not per controller: a new controller reuses the compiled steps
    return {"reset": jax.jit(env.reset_with), "step": jax.jit(env.step_with)}


@functools.lru_cache(maxsize=16)
def _act_fn(controller):
    def act(params, state, tokens, token_mask, keys):
        batched = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], (params, state))
        return controller.act(*batched, tokens, token_mask, keys).astype(jnp.float32)

    return jax.jit(act)
