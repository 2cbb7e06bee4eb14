"""The constraint solver's stopping rule as a throughput lever (issue 19, req. 2), in one process:
for each CG `tolerance` (the scene's is MuJoCo's default 1e-8, with 30 iterations), the full
`env.step` with the expert at batch B (no rendering; medians over repeats, compile excluded) and
the expert's success over N initial states of one task (the correctness gate of req. 2 for that
task; the lever is kept only if every suite's experts pass). The solver's iteration count is not
reported: MJX's `solve` does not write it back to `Data` (`solver_niter` stays 0). A vmapped
while loop runs until its slowest env stops, so a looser tolerance only pays when all do.

    python -m bench.solver_levers --task put_the_bowl_in_the_basket --tolerances 1e-8 1e-6 1e-4

Prints one JSON object; `--out F` also writes it. Runs under the MJX XLA flag (SPEC §9).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys


def _parse(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", default="put_the_bowl_in_the_basket")
    p.add_argument("--tolerances", type=float, nargs="+", default=[1e-8, 1e-6, 1e-4])
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--steps", type=int, default=20, help="control steps per timed call")
    p.add_argument("--episodes", type=int, default=128, help="expert episodes per tolerance")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = _parse(argv)
    if not 1 <= args.batch <= 128:
        print(f"solver_levers: --batch {args.batch} outside 1..128 (SPEC §9)", file=sys.stderr)
        return 2
    if any(not t > 0 for t in args.tolerances):
        print(f"solver_levers: --tolerances must be > 0, got {args.tolerances}", file=sys.stderr)
        return 2
    from envs.xla import set_mjx_flag

    set_mjx_flag()
    import jax
    import numpy as np
    from mujoco import mjx

    import envs
    from bench.common import machine, time_call
    from bench.envs import expert_rollout_fn
    from envs import batching

    out = {"task": args.task, "batch": args.batch, "machine": machine(), "rows": []}
    for tol in args.tolerances:
        env = envs.make(args.task, render=False)
        mm = copy.deepcopy(env.mj_model)  # scene.load_model is cached: never edit the shared one
        mm.opt.tolerance = tol
        env.mjx_model = mjx.put_model(mm)
        keys = jax.random.split(jax.random.PRNGKey(0), args.batch)

        def steps(s, k):  # `steps` control steps of the expert
            def body(s, k):
                return env.step(s, env.expert_action(s, k)), None

            return jax.lax.scan(body, s, jax.random.split(k, args.steps))[0]

        run = jax.jit(batching.chunked_vmap(steps))
        # Time from states >= 30 expert steps after reset (the arm moving, contacts live); these
        # calls also compile `run`, so the timing needs no warm-up of its own.
        states = jax.jit(jax.vmap(env.reset))(keys)
        for _ in range(-(-30 // args.steps)):
            states = run(states, keys)
        timing = time_call(run, states, keys, repeats=args.repeats, warmup=0)
        params = batching.stack_trees([env.params] * args.episodes)
        ok, _, div = expert_rollout_fn(env, env.max_steps)(
            params, jax.random.split(jax.random.PRNGKey(1), args.episodes)
        )
        row = {
            "tolerance": tol,
            "control_steps_per_s": args.batch * args.steps / (timing["median_ms"] / 1e3),
            "step_call_ms": timing,
            "expert_success": float(np.mean(ok)),
            "expert_episodes": args.episodes,
            "diverged": int(np.sum(div)),
        }
        out["rows"].append(row)
        print(json.dumps(row), flush=True)
    base = out["rows"][0]["control_steps_per_s"]
    for r in out["rows"]:
        r["speedup_vs_first"] = r["control_steps_per_s"] / base
    print(json.dumps(out, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
