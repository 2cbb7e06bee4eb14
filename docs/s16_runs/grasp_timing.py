"""Expert with the close phase shortened (min_steps) and/or the tool moving during the close."""

import sys, json
from envs.xla import set_mjx_flag

set_mjx_flag()
import jax, jax.numpy as jnp, numpy as np
import envs

# (close min_steps, z offset added to the close phase (tool keeps descending/pressing), lift speed)
VARS = [
    (16, 0.0, 0.8),
    (8, 0.0, 0.8),
    (4, 0.0, 0.8),
    (2, 0.0, 0.8),
    (1, 0.0, 0.8),
    (4, 0.0, 0.3),
    (16, 0.02, 0.8),
    (16, -0.02, 0.8),
]
N = 8
out = {}
for task in sys.argv[1:]:
    env = envs.make(task, render=False, observation="state")
    p0 = env.params

    def var(v):
        mn, dz, ls = v
        return p0.replace(
            wp_min=p0.wp_min.at[3].set(mn),
            wp_offset=p0.wp_offset.at[3, 2].add(dz),
            wp_speed=p0.wp_speed.at[4].set(ls),
        )

    params = [var(v) for v in VARS for _ in range(N)]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    keys = jnp.stack([jax.random.PRNGKey(1000 + i) for _ in VARS for i in range(N)])

    def run(p, k):
        s = env.reset_with(p, k)

        def body(c, t):
            s, k = c
            k, ke = jax.random.split(k)
            s = env.step_with(p, s, env.expert_action_with(p, s, ke, 0.0))
            return (s, k), s.info["success"]

        (s, _), succ = jax.lax.scan(body, (s, k), jnp.arange(int(p0.max_steps)))
        return succ[-1]

    succ = np.asarray(jax.jit(jax.vmap(run))(params, keys)).reshape(len(VARS), N)
    out[task] = {str(v): float(r.mean()) for v, r in zip(VARS, succ)}
    print(task, out[task], flush=True)
json.dump(out, open("/tmp/exp/s16/grasp_timing.json", "w"), indent=1)
