"""Session 15: where a failed pick-and-place episode stalls (analysis, not part of the package).

    python docs/s15_runs/trace.py RUN OUT.json TASK [TASK ...]   # 20 episodes each, eval seed 100

Plays each episode as docs/s13_runs/carry.py does (the Python-loop evaluator's compiled pieces,
whole-chunk execution) and records per step the tool position, the object site's position, the
gripper command and the env's expert phase tracker (`info["phase"]`: the waypoint the expert's
state machine would be at from the states the policy visits; it advances on reaching a waypoint
within its tolerance, or on the waypoint's time-out). Writes per episode: success, the phases
reached, the step, expert phase and tool-to-object offset where the policy first closes the
gripper, and the offset over the last 40 steps.
"""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs import scene, tasks
from leevla_jax.evaluation.evaluator import token_table
from leevla_jax.evaluation.protocol import EvalProtocol, initial_state_keys
from leevla_jax.evaluation.rollout import _act_fn, _env_fns
from leevla_jax.evaluation.trained_run import load_run

run = load_run(sys.argv[1])
protocol = EvalProtocol(episodes=20, seeds=(100,))
out = {}
for name in sys.argv[3:]:
    env = envs.make(name, image_size=run.model_cfg.image_size)
    controller = run.controller_factory()(env)
    fns, act = _env_fns(env), _act_fn(controller)
    tokens, mask = token_table([env.instruction], controller)
    obj = tasks.TASKS[name].success[0].a
    site = scene.name2id(env.mj_model, "site", obj)
    tool = env.ids.tool_site
    episodes = []
    for e, key in enumerate(initial_state_keys(name, 100, protocol.episodes)):
        state = fns["reset"](env.params, key)
        rows, success = [], False
        for t in range(protocol.wait_steps + env.max_steps):
            s = t - protocol.wait_steps
            if s < 0:
                action = jnp.asarray([0.0] * 6 + [-1.0])
            else:
                if s % controller.chunk == 0:
                    chunk = act(env.params, state, tokens[:1], mask[:1], jax.random.key(17)[None])[
                        0
                    ]
                action = chunk[s % controller.chunk]
            state = fns["step"](env.params, state, action)
            if s >= 0:
                d = state.data
                rows.append(
                    [int(state.info["phase"]), float(action[6])]
                    + np.asarray(d.site_xpos[tool]).tolist()
                    + np.asarray(d.site_xpos[site]).tolist()
                )
            if bool(state.info["success"]):
                success = True
                break
        r = np.array(rows)
        offset = r[-40:, 2:5] - r[-40:, 5:8]
        closed = np.flatnonzero(r[:, 1] > 0)
        first = int(closed[0]) if len(closed) else None
        ep = {
            "success": success,
            "first_close_step": first,
            "phase_at_first_close": None if first is None else int(r[first, 0]),
            "offset_cm_at_first_close": None
            if first is None
            else (100 * (r[first, 2:5] - r[first, 5:8])).round(1).tolist(),
            "steps": len(rows),
            "phases": sorted(set(r[:, 0].astype(int).tolist())),
            "last_phase": int(r[-1, 0]),
            "grip_closed_steps": int((r[:, 1] > 0).sum()),
            "last40_offset_cm_median": (100 * np.median(offset, axis=0)).round(1).tolist(),
            "last40_offset_cm_std": (100 * offset.std(axis=0)).round(2).tolist(),
        }
        episodes.append(ep)
        print(name, e, json.dumps(ep), flush=True)
    out[name] = episodes
with open(sys.argv[2], "w") as f:
    json.dump(out, f, indent=1)
