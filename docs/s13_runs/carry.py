"""Session 13: did a failed pick-and-place episode lift its object and drop it, or never lift it?
(analysis, not part of the package)

    python docs/s13_runs/carry.py RUN TASK [TASK ...]   # 20 episodes each, evaluation seed 100

Plays each episode with the Python-loop evaluator's compiled pieces (whole-chunk execution, the
protocol's default) and records the object's highest point over the episode. An episode's outcome
here can differ from the jitted evaluator's where contact amplifies the last-bit rounding of
another compiled program (docs/EVALUATION.md, "Slot recycling"); the counts are its own.
"""

import sys

import jax
import jax.numpy as jnp

import envs
from envs import scene, tasks
from leevla_jax.evaluation.evaluator import token_table
from leevla_jax.evaluation.protocol import EvalProtocol, initial_state_keys
from leevla_jax.evaluation.rollout import _act_fn, _env_fns
from leevla_jax.evaluation.trained_run import load_run

run = load_run(sys.argv[1])
protocol = EvalProtocol(episodes=20, seeds=(100,))
for name in sys.argv[2:]:
    env = envs.make(name, image_size=run.model_cfg.image_size)
    controller = run.controller_factory()(env)
    fns, act = _env_fns(env), _act_fn(controller)
    tokens, mask = token_table([env.instruction], controller)
    obj = tasks.TASKS[name].success[0].a
    site = scene.name2id(env.mj_model, "site", obj)
    rest = tasks.SCENE_REST_Z["goal"][obj]
    kinds = {"success": 0, "failed, lifted > 3 cm at some point": 0, "failed, never lifted": 0}
    for e, key in enumerate(initial_state_keys(name, 100, protocol.episodes)):
        state = fns["reset"](env.params, key)
        top, success = -1.0, False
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
            top = max(top, float(state.data.site_xpos[site, 2]))
            if bool(state.info["success"]):
                success = True
                break
        lifted = top > rest + 0.03
        kinds[
            "success"
            if success
            else "failed, lifted > 3 cm at some point"
            if lifted
            else "failed, never lifted"
        ] += 1
        print(name, e, success, round(100 * (top - rest), 1), flush=True)
    print(name, kinds, flush=True)
