"""Evaluation throughput with slot recycling (issue 19, item 3): episodes/min of
`evaluator.evaluate_suite` through fixed batches of `rollout.rollout_batch` (the old path,
`recycle=False`: each batch runs to the longest horizon of its tasks) vs recycled slots
(`rollout.rollout_queue`, the default), in the same run.

    python -m bench.eval_throughput [--checkpoint RUN_DIR] [--suite goal] [--tasks N]
                                    [--episodes 50] [--seed 0] [--batch 128] [--repeats 3]
                                    [--json OUT]

Controllers: the scripted expert (`rollout.expert_controller`, chunk 1: queried every step) and,
with `--checkpoint`, the run's trained policy (`checkpoint.load_run(RUN).controller_factory()`,
its whole chunk executed). The speed-up depends on the weights: a policy that succeeds early
frees its slots early, one that never succeeds runs every episode to its limit either way.

Per controller and path: one first call (compile + run, reported apart), then `--repeats`
timed calls, the two paths alternating so that changes of the machine's load hit both;
episodes/min = episodes / median seconds. Compiled functions are reused across calls (one
controller object per env). The expert gives the same per-episode outcomes on both paths
("same_outcomes": success, success step, diverged; "differing" counts the episodes that
differ; a policy sees rendered pixels, so rounding that differs between the two compiled
programs can change its actions). The first `--tasks` tasks of the suite (all by default),
`--episodes` per task, one seed. Ratios are taken in the same run (the machine is
shared: SPEC §9).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs.xla import set_mjx_flag  # noqa: E402

set_mjx_flag()  # before JAX initializes (SPEC §9)

import numpy as np  # noqa: E402

from leevla_jax import fileio  # noqa: E402
from leevla_jax.evaluation import evaluator, rollout  # noqa: E402
from leevla_jax.evaluation.protocol import MAX_BATCH, EvalProtocol  # noqa: E402

PATHS = {"batched": False, "recycled": True}  # name -> evaluate_suite(recycle=...)


def per_env(make_controller):
    """The same Controller object for the same env: jit caches on it, so repeats do not compile."""
    cache = {}

    def make(env):
        if env not in cache:
            cache[env] = make_controller(env)
        return cache[env]

    return make


def _same(a, b) -> bool:
    return bool(
        np.array_equal(a.success, b.success)
        and np.array_equal(a.success_step, b.success_step)
        and np.array_equal(a.diverged, b.diverged)
    )


def _differences(a, b) -> dict:
    """Episodes whose outcome differs between two SuiteOutcomes (a learned policy sees rendered
    pixels, so float rounding that differs between two compiled programs can change its actions)."""
    diff = (
        (a.success != b.success) | (a.success_step != b.success_step) | (a.diverged != b.diverged)
    )
    return {
        "episodes": int(diff.sum()),
        "success": int((a.success != b.success).sum()),
        "max_success_step_diff": int(np.abs(a.success_step - b.success_step).max()),
    }


def measure(
    name: str,
    make_controller,
    envs_list,
    protocol: EvalProtocol,
    repeats: int,
    suite: str,
    image_size: int,
) -> dict:
    """Episodes/min of both paths for one controller (module docstring)."""
    make = per_env(make_controller)
    run = lambda recycle: evaluator.evaluate_suite(
        suite,
        make,
        protocol,
        image_size=image_size,
        progress=False,
        envs_list=envs_list,
        recycle=recycle,
    )
    first, outcome, times = {}, {}, {p: [] for p in PATHS}
    for path, recycle in PATHS.items():
        t0 = time.perf_counter()
        outcome[path] = run(recycle)
        first[path] = time.perf_counter() - t0
    for _ in range(repeats):
        for path, recycle in PATHS.items():
            t0 = time.perf_counter()
            out = run(recycle)
            times[path].append(time.perf_counter() - t0)
            if not _same(out, outcome[path]):
                raise RuntimeError(f"{name} / {path}: a repeat gave other outcomes")
    episodes = int(outcome["recycled"].success.size)
    res = {
        "controller": name,
        "episodes": episodes,
        "success": float(outcome["recycled"].success.mean()),
        "same_outcomes": _same(outcome["batched"], outcome["recycled"]),
        "differing": _differences(outcome["batched"], outcome["recycled"]),
    }
    for path in PATHS:
        med = statistics.median(times[path])
        res[path] = {
            "median_s": med,
            "min_s": min(times[path]),
            "max_s": max(times[path]),
            "all_s": [round(t, 3) for t in times[path]],
            "repeats": repeats,
            "first_call_s": first[path],
            "episodes_per_min": 60.0 * episodes / med,
        }
    res["recycled_over_batched"] = (
        res["recycled"]["episodes_per_min"] / res["batched"]["episodes_per_min"]
    )
    return res


def bench_throughput(
    checkpoint: str | None = None,
    *,
    suite: str = "goal",
    tasks: int | None = None,
    episodes: int = 50,
    seed: int = 0,
    batch: int = MAX_BATCH,
    repeats: int = 3,
) -> dict:
    import envs
    from bench.common import machine

    if suite not in envs.SUITES:
        raise ValueError(
            f"--suite: unknown suite {suite!r}; valid: {', '.join(sorted(envs.SUITES))}"
        )
    names = envs.SUITES[suite]
    if tasks is not None and not 1 <= tasks <= len(names):
        raise ValueError(f"--tasks must be in [1, {len(names)}] for suite {suite!r}, got {tasks}")
    if repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    protocol = EvalProtocol(episodes=episodes, seeds=(seed,), batch_size=batch)  # checks both
    controllers = [("expert", rollout.expert_controller, None)]
    image_size = 64  # the expert does not render; a policy needs its own resolution
    if checkpoint:
        from leevla_jax.evaluation.trained_run import load_run

        run = load_run(checkpoint)
        image_size = run.model_cfg.image_size
        controllers.append(
            (
                f"policy ({run.scale}, step {run.step})",
                run.controller_factory(),
                os.path.abspath(checkpoint),
            )
        )
    envs_list = evaluator.make_suite_envs(suite, image_size, names[:tasks])
    res = {
        "machine": machine(),
        "suite": suite,
        "tasks": [e.name for e in envs_list],
        "episodes_per_task": episodes,
        "seed": seed,
        "batch": min(batch, episodes * len(envs_list)),
        "image_size": image_size,
        "controllers": [],
    }
    for name, make, path in controllers:
        out = measure(name, make, envs_list, protocol, repeats, suite, image_size)
        if path:
            out["checkpoint"] = path
        res["controllers"].append(out)
    return res


def markdown(res: dict) -> str:
    lines = [
        f"Suite `{res['suite']}`, {len(res['tasks'])} tasks × {res['episodes_per_task']} "
        f"episodes (seed {res['seed']}), {res['batch']} slots; {res['machine']}.",
        "",
        "| controller | success | batched ep/min | recycled ep/min | recycled / batched | "
        "episodes differing |",
        "|---|---|---|---|---|---|",
    ]
    for c in res["controllers"]:
        lines.append(
            f"| {c['controller']} | {100 * c['success']:.1f} % | "
            f"{c['batched']['episodes_per_min']:.1f} | "
            f"{c['recycled']['episodes_per_min']:.1f} | "
            f"{c['recycled_over_batched']:.2f}× | {c['differing']['episodes']} |"
        )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="a trained run folder: also time its policy")
    ap.add_argument("--suite", default="goal")
    ap.add_argument("--tasks", type=int, default=None, help="the first N tasks (default: all)")
    ap.add_argument("--episodes", type=int, default=50, help="episodes per task")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=MAX_BATCH, help="EvalProtocol.batch_size")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="also write the results here")
    a = ap.parse_args(argv)
    res = bench_throughput(
        a.checkpoint,
        suite=a.suite,
        tasks=a.tasks,
        episodes=a.episodes,
        seed=a.seed,
        batch=a.batch,
        repeats=a.repeats,
    )
    print(markdown(res))
    if a.json:
        fileio.write_json(a.json, res, sort_keys=False)
    return res


if __name__ == "__main__":
    main()
