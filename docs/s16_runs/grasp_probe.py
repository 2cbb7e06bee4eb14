"""Session 16: does the scripted expert still grasp when its grasp is changed? (analysis)

    python docs/s16_runs/grasp_probe.py offset TASK [TASK ...]   # grasp moved by (dx, dy, dz)
    python docs/s16_runs/grasp_probe.py timing TASK [TASK ...]   # hold / close height / lift speed

Per variant, 8 initial states (keys 1000-1007), the expert without noise to the task's horizon;
prints and writes /tmp/exp/s16/grasp_MODE.json: the share of episodes that succeed. Phase indices
are those of `skills.pick_and_place`: 0 reach, 1-2 the descents, 3 the close, 4 the lift.
"""

import json
import sys

from envs.xla import set_mjx_flag

set_mjx_flag()  # SPEC §9: MJX on CPU, before JAX initializes

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402

N = 8
GRASP_PHASES = jnp.array([1, 2, 3])  # the two descents and the close
CLOSE, LIFT = 3, 4


def offset_variant(p0, off):
    """The grasp's descents and close moved by off = (dx, dy, dz) m."""
    return p0.replace(wp_offset=p0.wp_offset.at[GRASP_PHASES].add(jnp.asarray(off, jnp.float32)))


def timing_variant(p0, v):
    """v = (close min_steps, dz added to the close's target, lift speed)."""
    min_steps, dz, lift_speed = v
    return p0.replace(
        wp_min=p0.wp_min.at[CLOSE].set(min_steps),
        wp_offset=p0.wp_offset.at[CLOSE, 2].add(dz),
        wp_speed=p0.wp_speed.at[LIFT].set(lift_speed),
    )


MODES = {
    "offset": (
        offset_variant,
        [
            (0, 0, 0),
            (0, 0.01, 0),
            (0, -0.01, 0),
            (0, 0.02, 0),
            (0.01, 0, 0),
            (0, 0, -0.01),
            (0, 0, 0.01),
            (0, 0.01, -0.01),
        ],
    ),
    "timing": (
        timing_variant,
        [
            (16, 0.0, 0.8),
            (8, 0.0, 0.8),
            (4, 0.0, 0.8),
            (2, 0.0, 0.8),
            (1, 0.0, 0.8),
            (4, 0.0, 0.3),
            (16, 0.02, 0.8),
            (16, -0.02, 0.8),
        ],
    ),
}


def success_rates(task: str, variant, variants: list) -> dict:
    env = envs.make(task, render=False, observation="state")
    p0 = env.params
    params = [variant(p0, v) for v in variants for _ in range(N)]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    keys = jnp.stack([jax.random.PRNGKey(1000 + i) for _ in variants for i in range(N)])

    def run(p, k):
        def body(c, _):
            s, k = c
            k, ke = jax.random.split(k)
            s = env.step_with(p, s, env.expert_action_with(p, s, ke, 0.0))
            return (s, k), s.info["success"]

        _, succ = jax.lax.scan(body, (env.reset_with(p, k), k), None, length=int(p0.max_steps))
        return succ[-1]

    succ = np.asarray(jax.jit(jax.vmap(run))(params, keys)).reshape(len(variants), N)
    return {str(v): float(r.mean()) for v, r in zip(variants, succ)}


mode = sys.argv[1]
variant, variants = MODES[mode]
out = {}
for task in sys.argv[2:]:
    out[task] = success_rates(task, variant, variants)
    print(task, out[task], flush=True)
with open(f"/tmp/exp/s16/grasp_{mode}.json", "w") as f:
    json.dump(out, f, indent=1)
