"""Expert with its grasp (descents + close) offset by (dx, dy, dz): does the grasp still work?"""

import sys, json
from envs.xla import set_mjx_flag

set_mjx_flag()
import jax, jax.numpy as jnp, numpy as np
import envs

OFFS = [
    (0, 0, 0),
    (0, 0.01, 0),
    (0, -0.01, 0),
    (0, 0.02, 0),
    (0.01, 0, 0),
    (0, 0, -0.01),
    (0, 0, 0.01),
    (0, 0.01, -0.01),
]
N = 8
out = {}
for task in sys.argv[1:]:
    env = envs.make(task, render=False, observation="state") if True else None
    p0 = env.params
    grasp_phases = jnp.array([1, 2, 3])

    def with_off(off):
        o = p0.wp_offset.at[grasp_phases].add(jnp.asarray(off, jnp.float32))
        return p0.replace(wp_offset=o)

    params = [with_off(o) for o in OFFS for _ in range(N)]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    keys = jnp.stack([jax.random.PRNGKey(1000 + i) for _ in OFFS for i in range(N)])

    def run(p, k):
        s = env.reset_with(p, k)

        def body(c, t):
            s, k = c
            k, ke = jax.random.split(k)
            a = env.expert_action_with(p, s, ke, 0.0)
            s = env.step_with(p, s, a)
            return (s, k), s.info["success"]

        (s, _), succ = jax.lax.scan(body, (s, k), jnp.arange(int(p0.max_steps)))
        return succ[-1]

    succ = np.asarray(jax.jit(jax.vmap(run))(params, keys)).reshape(len(OFFS), N)
    out[task] = {str(o): float(r.mean()) for o, r in zip(OFFS, succ)}
    print(task, out[task], flush=True)
json.dump(out, open("/tmp/exp/s16/grasp_offset.json", "w"), indent=1)
