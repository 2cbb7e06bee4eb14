"""Benchmark of the MJX scenes (issue 3): physics throughput, expert success, renderer frames/s.

    python -m bench.envs --out docs/envs_bench.json

Sections (all on the goal-suite scene, CPU):
  physics  MJX physics steps/s under jax.vmap (batch 128, the largest safe vmap, SPEC §9) for the
           raw `mjx.step` and for the full `env.step` (IK + 10 substeps + predicate + expert
           tracker, no rendering), vs native `mujoco.rollout` with 1 and 2 threads on the same
           model, batch and control (the home-pose servo targets). Medians over repeats.
  experts  per-task expert success over `--episodes` initial states (keys 0..N-1 of
           PRNGKey(seed)) and the longest expert episode (first step the predicate held), which
           sets each task's `max_steps` (docs/ENVS.md).
  render   frames/s of the renderer: `bench/render.py`'s entry point if it exists.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from envs.xla import set_mjx_flag  # noqa: E402  (SPEC §9: before JAX starts its backend)

set_mjx_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout  # noqa: E402

import envs  # noqa: E402
from envs import batching, solver  # noqa: E402
from leevla_jax import fileio  # noqa: E402

try:
    from bench.common import machine
except ImportError:  # pragma: no cover
    machine = lambda: "unknown"


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_physics(
    batch: int = 128, control_steps: int = 20, repeats: int = 3, env_step: bool = True
) -> dict:
    """Physics steps/s of MJX (raw `mjx.step`; the full `env.step` unless env_step=False, which
    saves its compile) vs native `mujoco.rollout` with 1 and 2 threads, at one batch size."""
    env = envs.make(envs.SUITES["goal"][0], render=False)
    n_sub = envs.scene.N_SUBSTEPS
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    states = jax.jit(jax.vmap(env.reset))(keys)
    m = env.mjx_model

    def raw(d):
        return jax.lax.fori_loop(0, control_steps * n_sub, lambda _, x: solver.step(m, x), d)

    def full(s, k):
        def body(s, k):
            return env.step(s, env.expert_action(s, k)), None

        return jax.lax.scan(body, s, jax.random.split(k, control_steps))[0]

    raw_j = jax.jit(batching.chunked_vmap(raw))
    jax.block_until_ready(raw_j(states.data))
    t_raw = _median_time(lambda: raw_j(states.data), repeats)
    t_full = float("nan")
    if env_step:
        full_j = jax.jit(batching.chunked_vmap(full))
        jax.block_until_ready(full_j(states, keys))
        t_full = _median_time(lambda: full_j(states, keys), repeats)
    phys_steps = batch * control_steps * n_sub

    # Native: same initial states (qpos from the MJX resets), same servo targets, same step count.
    mm = env.mj_model
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    d0 = mujoco.MjData(mm)
    init = np.zeros((batch, mujoco.mj_stateSize(mm, spec)))
    qpos = np.asarray(states.data.qpos)
    for b in range(batch):
        d0.qpos[:] = qpos[b]
        d0.qvel[:] = 0
        mujoco.mj_getState(mm, d0, init[b], spec)
    ctrl = np.broadcast_to(np.asarray(env._ctrl0), (batch, control_steps * n_sub, mm.nu)).copy()
    native = {}
    for nthread in (1, 2):
        datas = [mujoco.MjData(mm) for _ in range(nthread)]
        run = lambda: rollout.rollout(mm, datas, init, ctrl, initial_warmstart=None)
        run()
        native[nthread] = phys_steps / _median_time(run, repeats)
    out = {
        "batch": batch,
        "physics_steps_per_call": phys_steps,
        "mjx_raw_physics_steps_per_s": phys_steps / t_raw,
        "mjx_env_physics_steps_per_s": phys_steps / t_full,
        "mjx_env_control_steps_per_s": batch * control_steps / t_full,
        "native_1thread_physics_steps_per_s": native[1],
        "native_2thread_physics_steps_per_s": native[2],
        "ncon_slots_mjx": int(states.data._impl.ncon),
    }
    out["mjx_raw_vs_native_2thread"] = out["mjx_raw_physics_steps_per_s"] / native[2]
    out["mjx_env_vs_native_2thread"] = out["mjx_env_physics_steps_per_s"] / native[2]
    return out


def expert_rollout_fn(env, horizon: int, chunk: int = 128):
    """jit(chunked vmap) of (params, key) -> (success bool, first success step i32 or -1)."""

    def one(p, key):
        s = env.reset_with(p, key)

        def body(s, k):
            s = env.step_with(p, s, env.expert_action_with(p, s, k))
            return s, s.info["success"]

        s, succ = jax.lax.scan(body, s, jax.random.split(key, horizon))
        first = jnp.where(jnp.any(succ), jnp.argmax(succ) + 1, -1)
        return s.info["success"], first, s.info["diverged"]

    return jax.jit(batching.chunked_vmap(one, chunk))


def bench_experts(episodes: int = 100, seed: int = 0, horizon: int = 300, chunk: int = 128) -> dict:
    names = envs.SUITES["goal"]
    env_list = [envs.make(n, render=False) for n in names]
    env = env_list[0]
    rows = [(i, k) for i in range(len(names)) for k in range(episodes)]
    pad = (-len(rows)) % chunk
    rows += [rows[-1]] * pad
    params = batching.stack_trees([env_list[i].params for i, _ in rows])
    base = jax.random.split(jax.random.PRNGKey(seed), episodes)
    keys = jnp.stack([base[k] for _, k in rows])
    f = expert_rollout_fn(env, horizon, chunk)
    t0 = time.perf_counter()
    succ, first, div = jax.block_until_ready(f(params, keys))
    wall = time.perf_counter() - t0
    succ, first, div = (np.asarray(x)[: len(rows) - pad] for x in (succ, first, div))
    out = {
        "episodes_per_task": episodes,
        "horizon": horizon,
        "seed": seed,
        "wall_s_incl_compile": wall,
        "tasks": {},
    }
    for i, n in enumerate(names):
        sl = slice(i * episodes, (i + 1) * episodes)
        f_ok = first[sl][succ[sl]]
        out["tasks"][n] = {
            "success_rate": float(succ[sl].mean()),
            "failed_keys": [int(k) for k in np.nonzero(~succ[sl])[0]],
            "diverged": int(div[sl].sum()),
            "longest_expert_episode": int(f_ok.max()) if f_ok.size else None,
            "median_expert_episode": float(np.median(f_ok)) if f_ok.size else None,
            "max_steps": env_list[i].max_steps,
        }
    return out


def bench_render(batch: int = 64, size: int = 64) -> dict:
    """The renderer's own benchmark (bench/render.py, owned by the renderer engineer) on this
    scene (its "goal" scene = this suite's reset states): frames/s per camera vs native
    mj_multiRay on the same rays."""
    try:
        from bench import render as br
    except ImportError as e:
        return {"skipped": f"bench/render.py not importable: {e!r}"}
    return br.main(["--scenes", "goal", "--batch", str(batch), "--size", str(size)])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", default="physics,experts,render")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--horizon", type=int, default=300)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--out", default=None, help="write the JSON results here too")
    a = ap.parse_args(argv)
    res = {"machine": machine(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
    for sec in a.sections.split(","):
        t0 = time.perf_counter()
        if sec == "physics":
            res[sec] = bench_physics(batch=a.batch)
        elif sec == "experts":
            res[sec] = bench_experts(episodes=a.episodes, horizon=a.horizon)
        elif sec == "render":
            res[sec] = bench_render()
        else:
            raise SystemExit(f"unknown section {sec!r}; valid: physics, experts, render")
        print(
            f"[{sec}] {time.perf_counter() - t0:.0f}s", json.dumps(res[sec], indent=1), flush=True
        )
    if a.out:
        fileio.write_json(a.out, res, sort_keys=False)


if __name__ == "__main__":
    main()
