"""Where one control step of a scene's env goes (issue 19): each phase of `Env.step_with` jitted
and vmapped over a batch on its own (medians over repeats, compile excluded), beside the whole
step, in one process, under the MJX XLA flag (SPEC §9).

    python -m bench.profile_env --task put_the_red_block_on_the_plate --batch 128 --repeats 5

The batch holds B initial states of the task stepped `--warm-steps` control steps by the expert
(so the arm is moving and contacts are live). Phases of one control step (envs/env.py):
  ik           sanitize + DLS IK -> ctrl (robot.action_to_ctrl)
  per substep (x scene.N_SUBSTEPS, mujoco.mjx._src.forward.step split at its calls):
    smooth       kinematics, com_pos, camlight, tendon, crb, factor_m
    collision    collision_driver.collision (contact generation)
    constraint   make_constraint (efc rows) + transmission
    dynamics     fwd_velocity, fwd_actuation, fwd_acceleration (+ sensors; none in our scenes)
    solve        the constraint solver (scene.py: Newton, <= 30 iterations, jnp Cholesky)
    integrate    Euler (scene.py: joint damping in the integrator)
  kinematics   the fresh kinematics after the substeps (obs / predicate / next IK)
  task         divergence guard, success predicate, expert phase tracker
  render       both 64 x 64 cameras
The phases are timed separately, so their sum differs from the step (XLA fuses across them).
Prints one JSON object; `--out F` also writes it. Uses private `mujoco.mjx._src` modules: a
benchmark, not library code.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


def _parse(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--task", default="put_the_red_block_on_the_plate")
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--warm-steps", type=int, default=40)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=None)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = _parse(argv)
    if not 1 <= args.batch <= 128:
        print(f"profile_env: --batch {args.batch} outside 1..128 (SPEC §9)", file=sys.stderr)
        return 2
    from envs.xla import set_mjx_flag

    set_mjx_flag()
    import jax
    import jax.numpy as jnp
    from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver

    import envs
    from bench.common import machine, time_call
    from envs import robot, scene, tasks
    from envs.solver import newton_without_lapack, step as scene_step

    env = envs.make(args.task, image_size=64, render=True)
    env_norender = envs.make(args.task, image_size=64, render=False)  # physics only
    m = env.mjx_model
    keys = jax.random.split(jax.random.key(0), args.batch)
    vstep = jax.jit(jax.vmap(env.step_with, in_axes=(None, 0, 0)))
    vexpert = jax.jit(jax.vmap(lambda s, k: env.expert_action_with(env.params, s, k, 0.0)))

    @jax.jit
    def warm(keys):  # the expert from reset, without rendering (compiles in a fraction)
        state = jax.vmap(env_norender.reset_with, in_axes=(None, 0))(env.params, keys)

        def body(state, t):
            act = jax.vmap(lambda s: env.expert_action_with(env.params, s, keys[0], 0.0))(state)
            return jax.vmap(env_norender.step_with, in_axes=(None, 0, 0))(
                env.params, state, act
            ), None

        return jax.lax.scan(body, state, jnp.arange(args.warm_steps))[0]

    state = warm(keys)
    state = state.replace(obs=jax.vmap(env._obs)(state.data))  # with both cameras
    action = vexpert(state, keys)
    d = state.data

    def vm(fn):
        return jax.jit(jax.vmap(fn))

    ik = vm(
        lambda d, a: d.replace(
            ctrl=robot.action_to_ctrl(m, d, env.ids, robot.sanitize_action(a), env.ik_iters)
        )
    )
    smooth_fn = vm(
        lambda d: smooth.factor_m(
            m,
            smooth.tendon_armature(
                m,
                smooth.crb(
                    m,
                    smooth.tendon(
                        m, smooth.camlight(m, smooth.com_pos(m, smooth.kinematics(m, d)))
                    ),
                ),
            ),
        )
    )
    collision = vm(lambda d: collision_driver.collision(m, d))
    constraint_fn = vm(lambda d: smooth.transmission(m, constraint.make_constraint(m, d)))
    dynamics = vm(
        lambda d: forward.fwd_acceleration(m, forward.fwd_actuation(m, forward.fwd_velocity(m, d)))
    )

    def solve_traced_as_the_scene(d):  # the scene's Newton, traced as envs.solver.step does
        with newton_without_lapack():
            return solver.solve(m, d)

    solve = vm(solve_traced_as_the_scene)
    integrate = vm(lambda d: forward.euler(m, d))
    substep = vm(lambda d: scene_step(m, d))
    kinematics = vm(env._kinematics)

    def task_phase(s, d_new):
        finite = jnp.all(jnp.isfinite(d_new.qpos)) & jnp.all(jnp.isfinite(d_new.qvel))
        success = s.info["success"] | tasks.success(env.params, d_new)
        return finite, env._advance_phase(env.params, {**s.info, "success": success}, d_new)

    task = vm(task_phase)
    render = vm(lambda d: (env.render(d, "agentview")[0], env.render(d, "eye_in_hand")[0]))
    physics = vm(env.physics_step)

    # The inputs each phase sees in a real substep.
    d_ctrl = ik(d, action)
    d_smooth = smooth_fn(d_ctrl)
    d_coll = collision(d_smooth)
    d_con = constraint_fn(d_coll)
    d_dyn = dynamics(d_con)
    d_solved = solve(d_dyn)
    t = lambda fn, *a: round(time_call(fn, *a, repeats=args.repeats, warmup=1)["median_ms"], 2)
    sub = {
        "smooth": t(smooth_fn, d_ctrl),
        "collision": t(collision, d_smooth),
        "constraint": t(constraint_fn, d_coll),
        "dynamics": t(dynamics, d_con),
        "solve": t(solve, d_dyn),
        "integrate": t(integrate, d_solved),
    }
    ms = {
        "ik": t(ik, d, action),
        **{f"substep.{k}": v for k, v in sub.items()},
        "substep (whole, jitted)": t(substep, d_ctrl),
        "kinematics": t(kinematics, d_solved),
        "task": t(task, state, d),
        "render (2 cameras)": t(render, d),
        "physics_step (ik + substeps + kinematics)": t(physics, d, action),
        "whole step": t(vstep, env.params, state, action),
    }
    vstep_nr = jax.jit(jax.vmap(env_norender.step_with, in_axes=(None, 0, 0)))
    ms["whole step, no render"] = t(vstep_nr, env.params, state, action)
    contacts = int(jnp.sum(d_coll._impl.contact.dist < 0)) if hasattr(d_coll, "_impl") else None
    result = {
        "machine": machine(),
        "task": args.task,
        "batch": args.batch,
        "warm_steps": args.warm_steps,
        "substeps": scene.N_SUBSTEPS,
        "repeats": args.repeats,
        "load_avg": os.getloadavg(),
        "ms": ms,
        "substep_ms_x_substeps": round(sum(sub.values()) * scene.N_SUBSTEPS, 1),
        "penetrating_contacts_in_batch": contacts,
        "control_steps_per_s_summed": round(args.batch / ms["whole step"] * 1e3, 1),
    }
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        from leevla_jax.fileio import write_text

        write_text(args.out, text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
