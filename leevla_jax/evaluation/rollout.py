"""Closed-loop rollouts: the jitted evaluator and the plain Python-loop one (SPEC §7).

Both run the same `Controller` (the learned policy or the scripted expert) through the same env
functions, so on the same initial states they give the same per-episode outcomes.

Jitted: one `lax.scan` over control steps whose body queries the controller (rendering both
cameras) when the chunk is used up, picks the chunk's action and steps the physics, all vmapped
over up to 128 episodes (SPEC §9) that may belong to different tasks of the same scene (task
parameters are a per-episode pytree). Python loop: one episode at a time, one jitted controller
call per chunk and one jitted env step per control step, as LIBERO's client does.

Chunk execution (protocol.py): by default the whole chunk of T actions is executed before the
next query. `replan_every = k` queries every k <= T steps and executes the newest chunk's
actions; `temporal_ensemble = m` executes ACT's temporal ensemble: at policy step s the action is
sum_i w_i a_i[s] / sum_i w_i over the chunks a_i predicted so far that cover s, ordered oldest
first, w_i = exp(-m i). The scan keeps a fixed ring buffer of the last ceil(T / k) chunks and the
step each was predicted at (older chunks no longer cover the current step); the Python loop keeps
a plain list of (step, chunk) predictions, as ACT's client does.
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
    """act(task_params[B], state[B], tokens i32[B, M], token_mask bool[B, M], key) -> raw env
    actions f32[B, chunk, 7]; batched, jittable. By default the whole chunk is executed before the
    next call (see the module docstring for re-querying and temporal ensembling)."""

    chunk: int
    act: Callable[..., jax.Array]
    name: str = "controller"
    # instructions -> (tokens i32[B, M], mask bool[B, M]); None: byte-level (the expert ignores
    # them). A policy passes its own tokenizer's (a pretrained backbone's tokenizer.json).
    tokenize: Callable | None = None


def render_views(env, data):
    """Both cameras of a batch of mjx.Data -> (agentview u8[B,H,W,3], eye_in_hand u8[B,H,W,3])."""
    one = lambda d, cam: env.render(d, cam)[0]
    return (jax.vmap(lambda d: one(d, "agentview"))(data),
            jax.vmap(lambda d: one(d, "eye_in_hand"))(data))


def policy_controller(env, policy, params, stats: NormStats) -> Controller:
    """The learned policy: render, normalize proprio, predict a normalized chunk, un-normalize."""

    def act(task_params, state, tokens, token_mask, key):
        del task_params, key  # the policy is deterministic and reads the task from the tokens
        agentview, wrist = render_views(env, state.data)
        proprio = normalize_proprio(state.obs["proprio"], stats)
        actions = policy.apply_tokens(params, agentview, wrist, proprio, tokens, token_mask)
        return unnormalize_actions(actions, stats)

    return Controller(policy.cfg.chunk, act, "policy", policy.token_table)


def expert_controller(env) -> Controller:
    """The scripted expert (no noise), queried every step (chunk 1): it is closed-loop by design."""

    def act(task_params, state, tokens, token_mask, key):
        del tokens, token_mask
        keys = jax.random.split(key, state.reward.shape[0])
        return jax.vmap(lambda p, s, k: env.expert_action_with(p, s, k, 0.0))(
            task_params, state, keys)[:, None]

    return Controller(1, act, "expert")


def buffer_slots(chunk: int, replan_every: int | None = None,
                 temporal_ensemble: float | None = None) -> int:
    """Chunks the rollout keeps: 1 (the newest) without ensembling, else ceil(T / k): a chunk
    predicted k·ceil(T/k) >= T steps ago no longer covers the current step."""
    k = query_interval(chunk, replan_every, temporal_ensemble)
    return 1 if temporal_ensemble is None else -(-chunk // k)


def empty_buffer(batch: int, slots: int, chunk: int):
    """(chunks f32[B, n, T, 7], starts i32[n]): no chunk yet (a start of -T covers no step >= 0)."""
    return (jnp.zeros((batch, slots, chunk, 7), jnp.float32),
            jnp.full((slots,), -chunk, jnp.int32))


def push_chunk(buffer, new, step, replan_every: int):
    """Store the chunk f32[B, T, 7] predicted at policy step `step` (a multiple of k) in slot
    (step // k) % n, over the oldest one."""
    chunks, starts = buffer
    slot = (step // replan_every) % starts.shape[0]
    return chunks.at[:, slot].set(new.astype(jnp.float32)), starts.at[slot].set(step)


def buffer_action(buffer, step, temporal_ensemble: float | None = None):
    """The action f32[B, 7] executed at policy step `step` (>= the newest start): the newest
    chunk's, or ACT's exp(-m·i)-weighted mean (i = 0 oldest) over the chunks covering `step`."""
    chunks, starts = buffer
    length = chunks.shape[2]  # T
    age = step - starts                                         # [n]
    picked = jnp.take_along_axis(
        chunks, jnp.clip(age, 0, length - 1)[None, :, None, None], axis=2)[:, :, 0]  # [B, n, 7]
    if temporal_ensemble is None:
        return picked[:, jnp.argmax(starts)]
    covers = (age >= 0) & (age < length)
    rank = jnp.sum(covers[None, :] & (starts[None, :] < starts[:, None]), axis=1)  # older ones
    w = jnp.where(covers, jnp.exp(-float(temporal_ensemble) * rank.astype(jnp.float32)), 0.0)
    return jnp.einsum("n,bnd->bd", w / jnp.sum(w), picked)


@functools.partial(jax.jit, static_argnames=("env", "controller", "horizon", "wait_steps", "record",
                                             "replan_every", "temporal_ensemble"))
def rollout_batch(env, controller: Controller, task_params, reset_keys, tokens, token_mask, limits,
                  act_key, *, horizon: int, wait_steps: int, record: int = 0,
                  replan_every: int | None = None, temporal_ensemble: float | None = None):
    """Run B episodes in closed loop for `horizon` control steps.

    task_params: TaskParams pytree with leading axis B; reset_keys: [B] keys; tokens/token_mask:
    [B, M]; limits: i32[B] = wait_steps + the task's max_steps (success counts only within it).
    replan_every / temporal_ensemble: the chunk execution (module docstring; None: the whole
    chunk). Returns {"success": bool[B], "success_step": i32[B] (first step index of success, -1
    if none), "diverged": bool[B], "final_qpos": f32[B, nq]} and, when record > 0, "frames":
    u8[horizon, record, H, W, 3] (agentview of the first `record` episodes after each step).
    """
    batch = reset_keys.shape[0]
    k = query_interval(controller.chunk, replan_every, temporal_ensemble)
    slots = buffer_slots(controller.chunk, replan_every, temporal_ensemble)
    state = jax.vmap(env.reset_with)(task_params, reset_keys)
    buffer = empty_buffer(batch, slots, controller.chunk)

    def body(carry, t):
        state, buffer, success, success_step = carry
        s = t - wait_steps  # policy step
        need = (s >= 0) & (s % k == 0)
        buffer = jax.lax.cond(
            need, lambda: push_chunk(buffer, controller.act(
                task_params, state, tokens, token_mask, jax.random.fold_in(act_key, t)), s, k),
            lambda: buffer)
        action = jnp.where(s < 0, jnp.asarray(DUMMY_ACTION),
                           buffer_action(buffer, s, temporal_ensemble))
        state = jax.vmap(env.step_with)(task_params, state, action)
        now = state.info["success"] & (t < limits) & ~success
        success_step = jnp.where(now, t, success_step)
        success = success | now
        frames = (render_views(env, jax.tree_util.tree_map(lambda x: x[:record], state.data))[0]
                  if record else None)
        return (state, buffer, success, success_step), frames

    init = (state, buffer, jnp.zeros(batch, bool), jnp.full(batch, -1, jnp.int32))
    (state, _, success, success_step), frames = jax.lax.scan(body, init, jnp.arange(horizon))
    out = {"success": success, "success_step": success_step, "diverged": state.info["diverged"],
           "final_qpos": state.data.qpos}
    if record:
        out["frames"] = frames
    return out


def rollout_python_loop(env, controller: Controller, task_params, reset_key, tokens, token_mask,
                        limit: int, act_key, *, horizon: int, wait_steps: int,
                        replan_every: int | None = None,
                        temporal_ensemble: float | None = None) -> dict:
    """One episode, one jitted call per control step (the LIBERO-client way). Unbatched params,
    key and tokens [M]; returns the same fields as rollout_batch for one episode."""
    jitted = _python_loop_fns(env, controller)
    k = query_interval(controller.chunk, replan_every, temporal_ensemble)
    add = lambda x: jnp.asarray(x)[None]
    state = jitted["reset"](task_params, reset_key)
    predictions = []  # (policy step of the query, chunk [T, 7]), oldest first
    success, success_step = False, -1
    for t in range(horizon):
        s = t - wait_steps
        if s < 0:
            action = jnp.asarray(DUMMY_ACTION)
        else:
            if s % k == 0:
                chunk = jitted["act"](task_params, state, add(tokens), add(token_mask),
                                      jax.random.fold_in(act_key, t))[0]
                predictions.append((s, chunk))
            predictions = [(q, c) for q, c in predictions if s - q < controller.chunk]
            if temporal_ensemble is None:
                q, c = predictions[-1]
                action = c[s - q]
            else:
                action = ensemble_reference([np.asarray(c[s - q]) for q, c in predictions],
                                            temporal_ensemble)
        state = jitted["step"](task_params, state, action)
        if not success and t < limit and bool(state.info["success"]):
            success, success_step = True, t
    return {"success": success, "success_step": success_step,
            "diverged": bool(state.info["diverged"]), "final_qpos": np.asarray(state.data.qpos)}


def ensemble_reference(actions: list[np.ndarray], m: float) -> np.ndarray:
    """ACT's temporal ensemble of the actions [7] that the chunks covering a step predicted for
    it, oldest first: weights exp(-m * i), normalized."""
    w = np.exp(-float(m) * np.arange(len(actions)))
    return (np.tensordot(w / w.sum(), np.stack(actions).astype(np.float64), axes=1)
            .astype(np.float32))


def _python_loop_fns(env, controller):
    return {**_env_fns(env), "act": _act_fn(controller)}


@functools.lru_cache(maxsize=16)
def _env_fns(env):  # per env, not per controller: a new controller reuses the compiled steps
    return {"reset": jax.jit(env.reset_with), "step": jax.jit(env.step_with)}


@functools.lru_cache(maxsize=16)
def _act_fn(controller):
    def act(params, state, tokens, token_mask, key):
        batched = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], (params, state))
        return controller.act(*batched, tokens, token_mask, key).astype(jnp.float32)

    return jax.jit(act)


def stack_trees(trees: list[Any]):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)
