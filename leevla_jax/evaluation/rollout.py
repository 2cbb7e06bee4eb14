"""Closed-loop rollouts: the jitted evaluator and the plain Python-loop one (SPEC §7).

Both run the same `Controller` (the learned policy or the scripted expert) through the same env
functions, so on the same initial states they give the same per-episode outcomes.

Jitted: one `lax.scan` over control steps whose body queries the controller (rendering both
cameras) when the chunk is used up, picks the chunk's action and steps the physics, all vmapped
over up to 128 episodes (SPEC §9) that may belong to different tasks of the same scene (task
parameters are a per-episode pytree). Python loop: one episode at a time, one jitted controller
call per chunk and one jitted env step per control step, as LIBERO's client does.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

from leevla_jax.data.normalize import NormStats, normalize_proprio, unnormalize_actions
from leevla_jax.evaluation.protocol import DUMMY_ACTION


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """act(task_params[B], state[B], tokens i32[B, M], token_mask bool[B, M], key) -> raw env
    actions f32[B, chunk, 7]; batched, jittable. The whole chunk is executed before the next call."""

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


def _step_action(t, wait_steps, queue, chunk):
    index = jnp.maximum(t - wait_steps, 0) % chunk
    return jnp.where(t < wait_steps, jnp.asarray(DUMMY_ACTION), queue[:, index])


@functools.partial(jax.jit, static_argnames=("env", "controller", "horizon", "wait_steps", "record"))
def rollout_batch(env, controller: Controller, task_params, reset_keys, tokens, token_mask, limits,
                  act_key, *, horizon: int, wait_steps: int, record: int = 0):
    """Run B episodes in closed loop for `horizon` control steps.

    task_params: TaskParams pytree with leading axis B; reset_keys: [B] keys; tokens/token_mask:
    [B, M]; limits: i32[B] = wait_steps + the task's max_steps (success counts only within it).
    Returns {"success": bool[B], "success_step": i32[B] (first step index of success, -1 if
    none), "diverged": bool[B], "final_qpos": f32[B, nq]} and, when record > 0, "frames": u8[horizon, record, H, W, 3]
    (agentview of the first `record` episodes after each step).
    """
    batch = reset_keys.shape[0]
    state = jax.vmap(env.reset_with)(task_params, reset_keys)
    queue = jnp.zeros((batch, controller.chunk, 7), jnp.float32)

    def body(carry, t):
        state, queue, success, success_step = carry
        need = (t >= wait_steps) & ((t - wait_steps) % controller.chunk == 0)
        queue = jax.lax.cond(
            need, lambda: controller.act(task_params, state, tokens, token_mask,
                                         jax.random.fold_in(act_key, t)).astype(jnp.float32),
            lambda: queue)
        action = _step_action(t, wait_steps, queue, controller.chunk)
        state = jax.vmap(env.step_with)(task_params, state, action)
        now = state.info["success"] & (t < limits) & ~success
        success_step = jnp.where(now, t, success_step)
        success = success | now
        frames = (render_views(env, jax.tree_util.tree_map(lambda x: x[:record], state.data))[0]
                  if record else None)
        return (state, queue, success, success_step), frames

    init = (state, queue, jnp.zeros(batch, bool), jnp.full(batch, -1, jnp.int32))
    (state, _, success, success_step), frames = jax.lax.scan(body, init, jnp.arange(horizon))
    out = {"success": success, "success_step": success_step, "diverged": state.info["diverged"],
           "final_qpos": state.data.qpos}
    if record:
        out["frames"] = frames
    return out


def rollout_python_loop(env, controller: Controller, task_params, reset_key, tokens, token_mask,
                        limit: int, act_key, *, horizon: int, wait_steps: int) -> dict:
    """One episode, one jitted call per control step (the LIBERO-client way). Unbatched params,
    key and tokens [M]; returns the same fields as rollout_batch for one episode."""
    jitted = _python_loop_fns(env, controller)
    add = lambda x: jnp.asarray(x)[None]
    state = jitted["reset"](task_params, reset_key)
    queue = None
    success, success_step = False, -1
    for t in range(horizon):
        if t < wait_steps:
            action = jnp.asarray(DUMMY_ACTION)
        else:
            index = (t - wait_steps) % controller.chunk
            if index == 0:
                queue = jitted["act"](task_params, state, add(tokens), add(token_mask),
                                      jax.random.fold_in(act_key, t))
            action = queue[0, index]
        state = jitted["step"](task_params, state, action)
        if not success and t < limit and bool(state.info["success"]):
            success, success_step = True, t
    return {"success": success, "success_step": success_step,
            "diverged": bool(state.info["diverged"]), "final_qpos": np.asarray(state.data.qpos)}


@functools.lru_cache(maxsize=16)
def _python_loop_fns(env, controller):
    def act(params, state, tokens, token_mask, key):
        batched = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[None], (params, state))
        return controller.act(*batched, tokens, token_mask, key).astype(jnp.float32)

    return {"reset": jax.jit(env.reset_with), "step": jax.jit(env.step_with), "act": jax.jit(act)}


def stack_trees(trees: list[Any]):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)
