"""Closed-loop evaluation speed (issue 7, "Speed"): jitted evaluator vs the Python-loop one.

    python -m bench.eval [--checkpoint RUN_DIR] [--suite goal] [--batch 128] [--repeats 1]
                         [--py-episodes 2] [--py-steps 0] [--full-suite] [--json OUT]

On the same policy, protocol (SPEC §7, one seed) and the same initial states:

  jitted       `rollout.rollout_batch` (one `lax.scan` over the whole horizon, vmapped over
               `--batch` ≤ 128 episodes) on the first `--batch` episodes of the suite's episode
               table, in the order `evaluator.evaluate_suite` runs them (task 0's 50 episodes,
               then task 1's, ...). First call = compile + run; then `--repeats` warm calls.
  python loop  `rollout.rollout_python_loop` (one episode at a time, one jitted env step per
               control step, one jitted policy call per chunk, as LIBERO's client) on the first
               `--py-episodes` of those same episodes. It is slow, so it runs few episodes, and
               with `--py-steps S > 0` only the first S control steps of each (timed per
               episode-step and extrapolated linearly to the full horizon; the 10 cheap wait
               steps are a larger share of a truncated episode, so the extrapolation flatters
               the Python loop slightly, i.e. the ratio is conservative). With `--py-steps 0` the
               episodes run their full horizon and their outcomes are compared with the jitted
               ones (success, success step).
  full suite   10 tasks × 50 episodes, one seed: `--full-suite` runs `evaluator.evaluate_suite`
               for real (its own compile included); otherwise it is extrapolated as
               compile + ceil(500 / batch) × the warm batch time (every batch has the same padded
               shape and horizon, so each costs the same).

The jitted batch always runs the whole horizon (the scan does not stop at success); the Python
loop stops at an episode's end (success, divergence or its limit), as LIBERO's client does. With
a policy that never succeeds both run every episode to its limit, so the speed does not depend
on the weights: without `--checkpoint` a `mini` policy with freshly initialized parameters and
unit normalization statistics is used. (The evaluator itself recycles finished slots:
bench/eval_throughput.py.)
Ratios are taken in the same run (the machine is shared: SPEC §9).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from envs.xla import set_mjx_flag  # noqa: E402  (SPEC §9: before JAX starts its backend)

set_mjx_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from envs.batching import stack_trees  # noqa: E402
from leevla_jax import fileio  # noqa: E402
from leevla_jax.evaluation import evaluator, rollout  # noqa: E402
from leevla_jax.evaluation.protocol import MAX_BATCH, EvalProtocol, initial_state_keys  # noqa: E402


def fresh_policy(scale: str = "mini", seed: int = 0):
    """(make_controller, image_size, description) for a freshly initialized policy at `scale`.

    Unit normalization statistics (q01 = -1, q99 = 1): the un-normalization is an affine map
    either way, its values do not change the cost."""
    from leevla_jax.config import TRAIN_DEFAULTS, get_scale
    from leevla_jax.data.normalize import NormStats
    from leevla_jax.model import init_params
    from leevla_jax.model.policy import policy_for

    cfg = get_scale(scale)
    tc = TRAIN_DEFAULTS.get(scale, TRAIN_DEFAULTS["mini"])
    params = init_params(cfg, jax.random.key(seed))
    stats = NormStats(-np.ones(7), np.ones(7), -np.ones(8), np.ones(8))
    policy = policy_for(cfg, tc.crop_area if tc.augment else None)
    make = lambda env: rollout.policy_controller(env, policy, params, stats)
    return make, cfg.image_size, f"{scale}, freshly initialized parameters (seed {seed})"


def checkpoint_policy(path: str):
    """(make_controller, image_size, description) of a trained run folder."""
    from leevla_jax.evaluation.trained_run import load_run

    run = load_run(path)
    return (
        run.controller_factory(),
        run.model_cfg.image_size,
        f"{run.scale}, checkpoint {os.path.abspath(path)} (step {run.step})",
    )


def _episode_table(envs_list, protocol):
    """[(task index, seed index, episode)] in `evaluator.evaluate_suite`'s order (one scene)."""
    return [
        (i, s, e)
        for i in range(len(envs_list))
        for s in range(len(protocol.seeds))
        for e in range(protocol.episodes)
    ]


def _stats(times):
    return {
        "median_s": statistics.median(times),
        "min_s": min(times),
        "max_s": max(times),
        "repeats": len(times),
        "all_s": [round(t, 3) for t in times],
    }


def bench_eval(
    checkpoint: str | None = None,
    *,
    suite: str = "goal",
    batch: int = MAX_BATCH,
    repeats: int = 1,
    py_episodes: int = 2,
    py_steps: int = 0,
    full_suite: bool = False,
    seed: int = 0,
    episodes: int = 50,
) -> dict:
    """Episodes/min of the jitted vs the Python-loop evaluator and one full suite's time.

    Returns a JSON-able dict; the headline figures are "jitted_over_python" (target ≥ 5) and
    "full_suite_s" (target ≤ 900 s at `mini`)."""
    if not 1 <= batch <= MAX_BATCH:
        raise ValueError(f"--batch must be in [1, {MAX_BATCH}] (SPEC §9), got {batch}")
    if py_episodes < 1 or repeats < 1 or py_steps < 0:
        raise ValueError("--py-episodes and --repeats must be >= 1 and --py-steps >= 0")
    make_controller, image_size, policy_desc = (
        checkpoint_policy(checkpoint) if checkpoint else fresh_policy()
    )
    envs_list = evaluator.make_suite_envs(suite, image_size)
    protocol = EvalProtocol(episodes=episodes, seeds=(seed,))
    env = envs_list[0]  # one scene per suite: its functions serve every task (as evaluate_suite)
    controller = make_controller(env)
    table = _episode_table(envs_list, protocol)
    rows = table[:batch]
    tokens, token_mask = evaluator.token_table([e.instruction for e in envs_list])
    horizon = protocol.wait_steps + max(e.max_steps for e in envs_list)
    limits = [protocol.wait_steps + envs_list[i].max_steps for i, _, _ in rows]
    keys = {}
    for i, s, _ in rows:
        if (i, s) not in keys:
            keys[(i, s)] = initial_state_keys(
                envs_list[i].name, protocol.seeds[s], protocol.episodes
            )
    args = (
        stack_trees([envs_list[i].params for i, _, _ in rows]),
        jnp.stack([keys[(i, s)][e] for i, s, e in rows]),
        jnp.asarray(tokens[[i for i, _, _ in rows]]),
        jnp.asarray(token_mask[[i for i, _, _ in rows]]),
        jnp.asarray(limits, jnp.int32),
        jax.random.key(17),
    )
    static = dict(horizon=horizon, wait_steps=protocol.wait_steps)
    run = lambda: jax.device_get(rollout.rollout_batch(env, controller, *args, **static))

    # --- jitted: ahead-of-time compile (jit reuses the executable), then timed runs -----
    t0 = time.perf_counter()
    rollout.rollout_batch.lower(env, controller, *args, **static).compile()
    compile_s = time.perf_counter() - t0
    warm = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run()
        warm.append(time.perf_counter() - t0)
    jit = _stats(warm)
    jit_episode_s = jit["median_s"] / len(rows)
    res = {
        "policy": policy_desc,
        "suite": suite,
        "tasks": len(envs_list),
        "seed": seed,
        "horizon": horizon,
        "wait_steps": protocol.wait_steps,
        "chunk": controller.chunk,
        "batch": len(rows),
        "jitted": dict(
            jit,
            compile_s=compile_s,
            episodes_per_min=60.0 / jit_episode_s,
            episode_steps_per_s=len(rows) * horizon / jit["median_s"],
        ),
    }

    # --- Python loop on the first py_episodes of the same batch ------------------------
    py_rows = rows[:py_episodes]
    steps = horizon if py_steps == 0 else min(py_steps, horizon)
    py_fn = lambda i, s, e, h: rollout.rollout_python_loop(
        env,
        controller,
        envs_list[i].params,
        keys[(i, s)][e],
        tokens[i],
        token_mask[i],
        protocol.wait_steps + envs_list[i].max_steps,
        jax.random.key(17),
        horizon=h,
        wait_steps=protocol.wait_steps,
    )
    t0 = time.perf_counter()
    py_fn(*py_rows[0], protocol.wait_steps + controller.chunk + 1)  # compile reset/step/act
    py_compile_s = time.perf_counter() - t0
    per_episode, outcomes = [], []
    for i, s, e in py_rows:
        t0 = time.perf_counter()
        o = py_fn(i, s, e, steps)
        per_episode.append((time.perf_counter() - t0) * horizon / steps)  # full-horizon time
        outcomes.append(o)
    py = _stats(per_episode)
    py_episode_s = py["median_s"]
    res["python_loop"] = dict(
        py,
        episodes=len(py_rows),
        steps_run_per_episode=steps,
        extrapolated=steps < horizon,
        compile_s=py_compile_s,
        episodes_per_min=60.0 / py_episode_s,
        episode_steps_per_s=horizon / py_episode_s,
    )
    if steps == horizon:  # full episodes: the outcomes must agree (tests/test_evaluation.py)
        res["python_loop"]["same_outcomes"] = all(
            bool(o["success"]) == bool(out["success"][j])
            and int(o["success_step"]) == int(out["success_step"][j])
            for j, o in enumerate(outcomes)
        )
    res["jitted_over_python"] = (
        res["jitted"]["episodes_per_min"] / res["python_loop"]["episodes_per_min"]
    )
    res["jitted_success_rate_of_batch"] = float(np.mean(out["success"]))

    # --- one full suite (10 tasks × episodes, one seed) --------------------------------
    n_batches = math.ceil(len(table) / len(rows))
    res["full_suite_episodes"] = len(table)
    res["full_suite_batches"] = n_batches
    res["full_suite_extrapolated_s"] = compile_s + n_batches * jit["median_s"]
    if full_suite:
        t0 = time.perf_counter()
        outcome = evaluator.evaluate_suite(
            suite,
            make_controller,
            EvalProtocol(episodes=episodes, seeds=(seed,), batch_size=len(rows)),
            image_size=image_size,
            progress=False,
            envs_list=envs_list,
        )
        res["full_suite_measured_s"] = time.perf_counter() - t0
        res["full_suite_success"] = float(outcome.success.mean())
    res["full_suite_s"] = res.get("full_suite_measured_s", res["full_suite_extrapolated_s"])
    res["full_suite_how"] = (
        "measured (evaluate_suite)"
        if full_suite
        else f"extrapolated: compile + {n_batches} x warm batch"
    )
    return res


def markdown(res: dict) -> str:
    j, p = res["jitted"], res["python_loop"]
    rng = lambda d, k="": f"{d['median_s']:.1f} ({d['min_s']:.1f}–{d['max_s']:.1f})"
    py_note = (
        f"{p['steps_run_per_episode']} of {res['horizon']} steps run per episode, "
        "extrapolated per episode-step"
        if p["extrapolated"]
        else "full episodes"
    )
    lines = [
        f"Policy: {res['policy']}; suite `{res['suite']}` ({res['tasks']} tasks), seed {res['seed']}, "
        f"horizon {res['horizon']} control steps ({res['wait_steps']} wait), chunk {res['chunk']}.",
        "",
        "| evaluator | episodes | s per batch / episode, median (min–max) | episodes/min | compile s |",
        "|---|---|---|---|---|",
        f"| jitted `rollout_batch` (vmap {res['batch']}) | {res['batch']} × {j['repeats']} | "
        f"{rng(j)} per batch | {j['episodes_per_min']:.1f} | {j['compile_s']:.0f} |",
        f"| Python loop (LIBERO client) | {p['episodes']} ({py_note}) | {rng(p)} per episode | "
        f"{p['episodes_per_min']:.2f} | {p['compile_s']:.0f} |",
        "",
        f"- episode-steps/s (control steps of all episodes together, each = policy share + "
        f"render share + 10 physics substeps + IK): jitted {j['episode_steps_per_s']:.1f} over "
        f"{res['batch']} episodes at once vs Python loop {p['episode_steps_per_s']:.1f} for one; "
        "where they are close, the loop is bound by the physics and policy arithmetic, not by "
        "Python dispatch, and vmapping episodes does not make that arithmetic cheaper per "
        "episode on this CPU (see the physics section: MJX steps/s barely grow with the batch)",
        f"- jitted / Python loop = **{res['jitted_over_python']:.1f}×** episodes/min (target ≥ 5×)"
        + (
            f"; same outcomes on the shared episodes: {p['same_outcomes']}"
            if "same_outcomes" in p
            else ""
        ),
        f"- one full suite ({res['full_suite_episodes']} episodes, {res['full_suite_batches']} batches): "
        f"**{res['full_suite_s'] / 60:.1f} min** ({res['full_suite_how']}; target ≤ 15 min)"
        + (
            f"; extrapolation from the batch: {res['full_suite_extrapolated_s'] / 60:.1f} min"
            if "full_suite_measured_s" in res
            else ""
        ),
    ]
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="run folder (train.py --out); default: a "
        "fresh mini policy (the speed does not depend on the weights)",
    )
    ap.add_argument("--suite", default="goal")
    ap.add_argument("--batch", type=int, default=MAX_BATCH)
    ap.add_argument("--repeats", type=int, default=1, help="warm calls of the jitted batch")
    ap.add_argument("--py-episodes", type=int, default=2)
    ap.add_argument(
        "--py-steps",
        type=int,
        default=0,
        help="control steps per Python-loop episode (0 = the full horizon)",
    )
    ap.add_argument("--full-suite", action="store_true", help="run the whole suite for real")
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)
    res = bench_eval(
        a.checkpoint,
        suite=a.suite,
        batch=a.batch,
        repeats=a.repeats,
        py_episodes=a.py_episodes,
        py_steps=a.py_steps,
        full_suite=a.full_suite,
    )
    print(markdown(res))
    if a.json:
        fileio.write_json(a.json, res, sort_keys=False)
    return res


if __name__ == "__main__":
    main()
