"""The physics levers of issue 19, req. 2, measured in one process: per variant of the scene's
solver settings, the full `env.step` with the expert at batch B (no rendering; medians over
repeats, compile excluded) and the expert's success over N initial states of one task (the
correctness gate of req. 2 for that task; a lever is kept only if every suite's experts pass).

A variant is `base` (the scene as it is) or comma-separated edits of it:
    tolerance=X        CG/Newton stopping tolerance (the scene: MuJoCo's default 1e-8)
    iterations=N       solver iterations (the scene: 30); ls_iterations=N line search (10)
    solver=newton|cg   the scene: Newton (since session 20; CG before). Newton's Cholesky is MJX's
                       `jax.scipy.linalg.cho_factor`, JAX's batched LAPACK kernel under vmap, the
                       one that deadlocked vmapped MJX here (docs/ENVS.md "No LAPACK"); the env
                       steps through `envs.solver.step`, which traces it with the unrolled jnp
                       Cholesky of envs.ik
    max_geom_pairs=N   box-box pairs the broad phase keeps per step (the scene: 8)
    substeps=N         physics steps per 20 Hz control step (the scene: 10 x 5 ms); the timestep
                       becomes 50 ms / N
The solver's iteration count is not reported: MJX's `solve` does not write it back to `Data`
(`solver_niter` stays 0). A vmapped while loop runs until its slowest env stops, so a looser
tolerance only pays when all do.

    python -m bench.solver_levers --task put_the_bowl_in_the_basket --tolerances 1e-8 1e-6 1e-4
    python -m bench.solver_levers --variants base solver=cg max_geom_pairs=4 substeps=5

Prints one JSON object (rows in the order given; the speedups are against the first); `--out F`
also writes it. Runs under the MJX XLA flag (SPEC §9).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import sys

# key -> (parse, what the value must satisfy)
_EDITS = {
    "tolerance": (float, lambda v: v > 0, "> 0"),
    "iterations": (int, lambda v: v >= 1, ">= 1"),
    "ls_iterations": (int, lambda v: v >= 1, ">= 1"),
    "solver": (str, lambda v: v in ("cg", "newton"), "cg or newton"),
    "max_geom_pairs": (int, lambda v: v >= 1, ">= 1"),
    "substeps": (int, lambda v: v >= 1, ">= 1"),
}


def parse_variant(spec: str) -> dict:
    """'solver=newton,iterations=10' -> {"solver": "newton", "iterations": 10}; 'base' -> {}.
    Raises ValueError naming the bad edit."""
    if spec == "base":
        return {}
    edits = {}
    for item in spec.split(","):
        key, sep, raw = item.partition("=")
        if not sep or key not in _EDITS:
            raise ValueError(f"variant {spec!r}: {item!r} is not one of {sorted(_EDITS)}=VALUE")
        parse, ok, want = _EDITS[key]
        try:
            value = parse(raw)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise ValueError(f"variant {spec!r}: {key} must be {want}, got {raw!r}")
        edits[key] = value
    return edits


@contextlib.contextmanager
def scene_variant(env, edits: dict):
    """Inside the block `env` steps with the edited model (its mjx_model and reset template
    replaced, restored on exit); everything traced inside it (the jitted step, the rollout) keeps
    the edit."""
    import mujoco
    from mujoco import mjx

    from envs import scene

    mm = copy.deepcopy(env.mj_model)  # scene.load_model is cached: never edit the shared one
    for key in ("tolerance", "iterations", "ls_iterations"):
        if key in edits:
            setattr(mm.opt, key, edits[key])
    if "solver" in edits:
        mm.opt.solver = {"cg": mujoco.mjtSolver.mjSOL_CG, "newton": mujoco.mjtSolver.mjSOL_NEWTON}[
            edits["solver"]
        ]
    if "max_geom_pairs" in edits:
        i = scene.name2id(mm, "numeric", "max_geom_pairs")
        mm.numeric_data[mm.numeric_adr[i]] = edits["max_geom_pairs"]
    substeps = edits.get("substeps", scene.N_SUBSTEPS)
    if "substeps" in edits:  # keep the 20 Hz control step
        mm.opt.timestep = scene.TIMESTEP * scene.N_SUBSTEPS / substeps
    saved = env.mjx_model, env._data0, scene.N_SUBSTEPS
    env.mjx_model = mjx.put_model(mm)
    env._data0 = mjx.make_data(env.mjx_model)  # its contact arrays follow max_geom_pairs
    scene.N_SUBSTEPS = substeps  # env.physics_step reads it at trace time
    try:
        yield env
    finally:
        env.mjx_model, env._data0, scene.N_SUBSTEPS = saved


def _parse(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", default="put_the_bowl_in_the_basket")
    p.add_argument("--variants", nargs="+", default=None, help="variant specs (see above)")
    p.add_argument(
        "--tolerances", type=float, nargs="+", default=None, help="= --variants tolerance=X ..."
    )
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--steps", type=int, default=20, help="control steps per timed call")
    p.add_argument("--episodes", type=int, default=128, help="expert episodes per variant")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=None)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = _parse(argv)
    if not 1 <= args.batch <= 128:
        print(f"solver_levers: --batch {args.batch} outside 1..128 (SPEC §9)", file=sys.stderr)
        return 2
    if args.tolerances is not None and any(not t > 0 for t in args.tolerances):
        print(f"solver_levers: --tolerances must be > 0, got {args.tolerances}", file=sys.stderr)
        return 2
    specs = (args.variants or []) + [f"tolerance={t!r}" for t in args.tolerances or []]
    try:
        variants = [(s, parse_variant(s)) for s in specs or ["base"]]
    except ValueError as e:
        print(f"solver_levers: {e}", file=sys.stderr)
        return 2
    from envs.xla import set_mjx_flag

    set_mjx_flag()
    import jax
    import numpy as np

    import envs
    from bench.common import machine, time_call
    from bench.envs import expert_rollout_fn
    from envs import batching

    out = {"task": args.task, "batch": args.batch, "machine": machine(), "rows": []}
    for spec, edits in variants:
        env = envs.make(args.task, render=False)
        keys = jax.random.split(jax.random.PRNGKey(0), args.batch)

        def steps(s, k):  # `steps` control steps of the expert
            def body(s, k):
                return env.step(s, env.expert_action(s, k)), None

            return jax.lax.scan(body, s, jax.random.split(k, args.steps))[0]

        with scene_variant(env, edits):
            run = jax.jit(batching.chunked_vmap(steps))
            # Time from states >= 30 expert steps after reset (the arm moving, contacts live);
            # these calls also compile `run`, so the timing needs no warm-up of its own.
            states = jax.jit(jax.vmap(env.reset))(keys)
            for _ in range(-(-30 // args.steps)):
                states = run(states, keys)
            timing = time_call(run, states, keys, repeats=args.repeats, warmup=0)
            params = batching.stack_trees([env.params] * args.episodes)
            ok, _, div = expert_rollout_fn(env, env.max_steps)(
                params, jax.random.split(jax.random.PRNGKey(1), args.episodes)
            )
        row = {
            "variant": spec,
            **edits,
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
