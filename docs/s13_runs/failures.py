"""Session 13: where the default's closed-loop failures end (analysis, not part of the package).

    python docs/s13_runs/failures.py RUN OUT.json   # 20 episodes per task, evaluation seed 100

Runs the evaluation of `eval.py --episodes 20 --seeds 1 --first-seed 100` (two worker processes)
and classifies every failed episode of the pick-and-place tasks by its final state (the
`final_qpos` of the episode's last step, native MuJoCo kinematics): the object still lifted
(> 2 cm above its rest height: held or hovering at the horizon), resting inside its start box
(never moved, or put back), or resting elsewhere, with its distance to the target site.
"""

import json
import sys

import mujoco
import numpy as np

from envs import scene, tasks
from leevla_jax.evaluation.evaluator import suite_tasks
from leevla_jax.evaluation.protocol import EvalProtocol
from leevla_jax.evaluation.trained_run import load_run
from leevla_jax.evaluation.workers import evaluate_suite_in_workers

run, out_path = sys.argv[1], sys.argv[2]
names = suite_tasks("goal")
# The rollout's outcome is kept: the classification reruns on it without a new evaluation.
raw_path = out_path + ".outcome.json"
try:
    with open(raw_path) as f:
        raw = json.load(f)
except FileNotFoundError:
    raw = None
if raw is None:
    outcome = evaluate_suite_in_workers(
        run,
        load_run(run).step,
        "online",
        "goal",
        names,
        EvalProtocol(episodes=20, seeds=(100,)),
        2,
        out_dir=out_path + ".d",
        videos_per_task=0,
    )
    raw = {"success": outcome.success.tolist(), "final_qpos": outcome.final_qpos.tolist()}
    with open(raw_path, "w") as f:
        json.dump(raw, f)
success, final_qpos = np.asarray(raw["success"]), np.asarray(raw["final_qpos"])
m = scene.load_model("goal")
d = mujoco.MjData(m)
rows = {}
for ti, name in enumerate(names):
    spec = tasks.TASKS[name]
    cond = spec.success[0]
    obj, target = cond.a, cond.b
    if cond.kind != "in_box":  # drawer, button
        continue
    (xlo, xhi), (ylo, yhi) = tasks.DEFAULT_INIT[obj]
    rest = tasks.SCENE_REST_Z["goal"][obj]
    sid_o, sid_t = scene.name2id(m, "site", obj), scene.name2id(m, "site", target)
    kinds = {"success": 0, "lifted": 0, "in start box": 0, "elsewhere": 0}
    dist = []
    for e in range(20):
        if success[ti, 0, e]:
            kinds["success"] += 1
            continue
        d.qpos[:] = final_qpos[ti, 0, e]
        mujoco.mj_kinematics(m, d)
        p = d.site_xpos[sid_o]
        if p[2] > rest + 0.02:
            kinds["lifted"] += 1
        elif xlo - 0.01 <= p[0] <= xhi + 0.01 and ylo - 0.01 <= p[1] <= yhi + 0.01:
            kinds["in start box"] += 1
        else:
            kinds["elsewhere"] += 1
            dist.append(float(np.linalg.norm(p[:2] - d.site_xpos[sid_t][:2])))
    rows[name] = {**kinds, "elsewhere_target_dist_cm": [round(100 * x, 1) for x in dist]}
    print(name, rows[name], flush=True)
with open(out_path, "w") as f:
    json.dump({"run": run, "success": float(success.mean()), "tasks": rows}, f, indent=1)
print("success", success.mean())
