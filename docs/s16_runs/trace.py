"""Session 16: what a pick-and-place episode does after the policy first closes the gripper
(analysis, not part of the package).

    python docs/s16_runs/trace.py RUN OUT.json EPISODES TASK [TASK ...]   # eval seed 100

Plays episodes with the Python-loop evaluator (`rollout_python_loop`, whole-chunk execution, its
per-step `observe` hook) and records per step: the gripper command, the finger joints, the tool
and the task's object positions. Writes the rows per episode with a summary: where the tool was
when the gripper first closed, how many steps it stayed closed before the tool rose 1 cm, the
object's highest lift and how often the gripper re-opened.
"""

import json
import sys

from envs.xla import set_mjx_flag

set_mjx_flag()  # SPEC §9: MJX on CPU, before JAX initializes

import jax  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs import scene, tasks  # noqa: E402
from leevla_jax.evaluation.evaluator import token_table  # noqa: E402
from leevla_jax.evaluation.protocol import EvalProtocol, initial_state_keys  # noqa: E402
from leevla_jax.evaluation.rollout import rollout_python_loop  # noqa: E402
from leevla_jax.evaluation.trained_run import load_run  # noqa: E402


def summary(rows: np.ndarray, rest_z: float) -> dict:
    """rows [S, 1 + 2 + 3 + 3]: grip command, finger qpos, tool xyz, object xyz (policy steps)."""
    grip, tool, obj = rows[:, 0], rows[:, 3:6], rows[:, 6:9]
    closed = np.flatnonzero(grip > 0)
    if not len(closed):
        return {"closed": False}
    c = int(closed[0])
    rises = np.flatnonzero(tool[c:, 2] > tool[c, 2] + 0.01)
    rise = int(rises[0]) if len(rises) else None  # closed steps before the tool rose 1 cm
    opened = np.flatnonzero(grip[c:] < 0)
    return {
        "closed": True,
        "first_close_step": c,
        "offset_cm": (100 * (tool[c] - obj[c])).round(1).tolist(),
        "closed_steps_before_rise": rise,
        "reopen_after": int(opened[0]) if len(opened) else None,
        "tool_move_cm_while_closed_before_rise": round(
            100 * float(np.linalg.norm(tool[c + (rise or 0)] - tool[c])), 1
        ),
        "finger_at_rise": None if rise is None else rows[c + rise, 1:3].round(4).tolist(),
        "object_max_lift_cm": round(100 * float(obj[c:, 2].max() - rest_z), 1),
    }


run = load_run(sys.argv[1])
n_episodes = int(sys.argv[3])
protocol = EvalProtocol(episodes=n_episodes, seeds=(100,))
out = {}
for name in sys.argv[4:]:
    env = envs.make(name, image_size=run.model_cfg.image_size)
    controller = run.controller_factory()(env)
    tokens, mask = token_table([env.instruction], controller)
    site = scene.name2id(env.mj_model, "site", tasks.TASKS[name].success[0].a)
    fq = np.asarray(env.ids.finger_qpos)
    episodes = []
    for e, key in enumerate(initial_state_keys(name, 100, n_episodes)):
        rows = []

        def observe(t, action, state):
            if t >= protocol.wait_steps:
                d = state.data
                rows.append(
                    [float(action[6]), *np.asarray(d.qpos[fq]).tolist()]
                    + np.asarray(d.site_xpos[env.ids.tool_site]).tolist()
                    + np.asarray(d.site_xpos[site]).tolist()
                )

        res = rollout_python_loop(
            env,
            controller,
            env.params,
            key,
            tokens[0],
            mask[0],
            protocol.wait_steps + env.max_steps,
            jax.random.key(17),
            wait_steps=protocol.wait_steps,
            observe=observe,
        )
        r = np.array(rows)
        ep = {
            "success": res["success"],
            **summary(r, rest_z=float(r[0, 8])),
            "rows": r.round(4).tolist(),
        }
        episodes.append(ep)
        print(name, e, json.dumps({k: v for k, v in ep.items() if k != "rows"}), flush=True)
    out[name] = episodes
with open(sys.argv[2], "w") as f:
    json.dump(out, f)
