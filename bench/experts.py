"""Expert success and episode lengths of the spatial / object / long suites (issue 4).

    python -m bench.experts \
        --suites spatial,object,long --episodes 100 --out docs/experts_bench.json

Every task's episodes start from initial states `fold_in(PRNGKey(seed), k)` for k in
[start, start + episodes) (independent of the sample size, so runs with other `--start` values
extend one another: results are merged per task and key into `--out`; chunks run in parallel
processes write separate files and `--merge A.json B.json ... --out OUT` combines them). All
episodes of a scene run in batches of `--batch` (<= 128, SPEC §9) vmapped envs, one jitted
`--segment`-step scan called repeatedly (one compile per scene and batch size); a batch stops
when every episode in it has succeeded or diverged, or after min(`--horizon`, its tasks'
max_steps) steps. Per task: success rate, longest / median first-success step (the step
after which the predicate first held), which sets the task's `max_steps` (docs/ENVS.md).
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
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs import batching, tasks  # noqa: E402
from leevla_jax import fileio  # noqa: E402

try:
    from bench.common import machine
except ImportError:  # pragma: no cover
    machine = lambda: "unknown"


def episode_key(seed: int, k: int) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(seed), k)


def segment_fn(env, segment: int):
    """jit(vmap) of (params[B], state[B], key[B]) -> (state[B], success bool[B, S])."""

    def one(p, s, key):
        def body(s, k):
            s = env.step_with(p, s, env.expert_action_with(p, s, k))
            return s, s.info["success"]

        return jax.lax.scan(body, s, jax.random.split(key, segment))

    return jax.jit(jax.vmap(one))


def run_episodes(
    names: list[str],
    keys: list[int],
    *,
    seed: int,
    batch: int,
    segment: int,
    horizon: int,
    log=print,
) -> tuple[dict, dict]:
    """All (task, key) episodes of ONE scene. Returns ({(task, key): (success, first_step,
    diverged)}, timings)."""
    env = envs.make(names[0], render=False)
    params = {n: envs.make(n, render=False).params for n in names}
    table = [(n, k) for n in names for k in keys]
    batch = -(-len(table) // -(-len(table) // batch))  # equal batches, little padding
    reset = jax.jit(jax.vmap(env.reset_with))
    seg = segment_fn(env, segment)
    out, t_start, steps_run, first_call = {}, time.perf_counter(), 0, None
    for lo in range(0, len(table), batch):
        rows = table[lo : lo + batch]
        padded = rows + [rows[-1]] * (batch - len(rows))
        p = batching.stack_trees([params[n] for n, _ in padded])
        ks = jnp.stack([episode_key(seed, k) for _, k in padded])
        state = reset(p, ks)
        hist = []
        t = 0
        cap = min(horizon, max(tasks.TASKS[n].max_steps for n, _ in rows))
        while t < cap:
            t0 = time.perf_counter()
            state, succ = seg(p, state, jax.vmap(lambda k: jax.random.fold_in(k, t))(ks))
            hist.append(np.asarray(succ))
            if first_call is None:
                first_call = time.perf_counter() - t0
            t += segment
            steps_run += batch * segment
            finished = np.asarray(state.info["success"] | state.info["diverged"])[: len(rows)]
            if finished.all():
                break
        hist = np.concatenate(hist, axis=1)
        div = np.asarray(state.info["diverged"])
        for r, row in enumerate(rows):
            s = bool(hist[r, -1])
            out[row] = (s, int(hist[r].argmax()) + 1 if s else -1, bool(div[r]))
        log(
            f"  batch {lo // batch + 1}/{-(-len(table) // batch)}: {t} steps, "
            f"{sum(out[r][0] for r in rows)}/{len(rows)} succeeded, {time.perf_counter() - t_start:.0f} s"
        )
    wall = time.perf_counter() - t_start
    return out, {
        "wall_s": wall,
        "first_segment_call_s": first_call,
        "env_steps": steps_run,
        "env_steps_per_s_after_compile": steps_run / max(wall - (first_call or 0), 1e-9),
    }


def summarize(records: dict) -> dict:
    """records: {key (str): [success, first_step, diverged]} of one task -> summary."""
    vals = list(records.values())
    firsts = [f for s, f, _ in vals if s]
    return {
        "episodes": len(vals),
        "successes": sum(s for s, _, _ in vals),
        "success_rate": sum(s for s, _, _ in vals) / max(len(vals), 1),
        "longest": max(firsts) if firsts else None,
        "median": statistics.median(firsts) if firsts else None,
        "failed_keys": sorted(int(k) for k, (s, _, _) in records.items() if not s),
        "diverged": sum(d for _, _, d in vals),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suites", default="spatial,object,long")
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--start", type=int, default=0, help="first initial-state key index")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--segment", type=int, default=40)
    ap.add_argument("--horizon", type=int, default=300, help="step cap per batch")
    ap.add_argument("--out", default="docs/experts_bench.json")
    ap.add_argument(
        "--merge",
        nargs="+",
        metavar="JSON",
        default=None,
        help="run nothing: merge these result files (e.g. of chunks run in parallel "
        "processes with different --start) into --out; a (task, key) measured "
        "twice must agree",
    )
    a = ap.parse_args(argv)
    if a.merge:
        return merge(a.merge, a.out)
    if not 1 <= a.batch <= 128:
        raise SystemExit(f"--batch must be in [1, 128] (SPEC §9), got {a.batch}")
    suites = a.suites.split(",")
    for s in suites:
        if s not in envs.SUITES:
            raise SystemExit(f"unknown suite {s!r}; valid: {', '.join(envs.SUITES)}")
    prev = {}
    if os.path.exists(a.out):
        with open(a.out) as f:
            prev = json.load(f)
    per_key = prev.get("per_key", {})
    scenes: dict[str, list[str]] = {}
    for s in suites:
        scenes.setdefault(envs.SUITE_SCENES[s], []).extend(envs.SUITES[s])
    runs = prev.get("runs", [])
    keys = list(range(a.start, a.start + a.episodes))
    for scene_name, names in scenes.items():
        print(f"scene {scene_name}: {len(names)} tasks x {len(keys)} episodes", flush=True)
        out, tm = run_episodes(
            names,
            keys,
            seed=a.seed,
            batch=a.batch,
            segment=a.segment,
            horizon=a.horizon,
            log=lambda m: print(m, flush=True),
        )
        for (n, k), v in out.items():
            per_key.setdefault(n, {})[str(k)] = list(v)
        runs.append(
            {
                "scene": scene_name,
                "keys": [a.start, a.start + a.episodes],
                "seed": a.seed,
                "batch": a.batch,
                "segment": a.segment,
                "horizon": a.horizon,
                "machine": machine(),
                "date": time.strftime("%Y-%m-%d %H:%M"),
                **tm,
            }
        )
    write_results(a.out, per_key, runs)
    return 0


def merge(files: list[str], out: str) -> int:
    per_key, runs = {}, []
    for path in files:
        with open(path) as f:
            res = json.load(f)
        for n, recs in res["per_key"].items():
            for k, v in recs.items():
                old = per_key.setdefault(n, {}).get(k)
                if old is not None and old != v:
                    raise SystemExit(
                        f"{path}: task {n} key {k} is {v} here but {old} in an earlier file"
                    )
                per_key[n][k] = v
        runs.extend(res["runs"])
    write_results(out, per_key, runs)
    return 0


def write_results(out: str, per_key: dict, runs: list) -> None:
    summary = {
        s: {n: summarize(per_key[n]) for n in envs.SUITES[s] if n in per_key}
        for s in envs.SUITES
        if any(n in per_key for n in envs.SUITES[s])
    }
    res = {"summary": summary, "per_key": per_key, "runs": runs}
    fileio.write_json(out, res, sort_keys=False)  # atomic: a crash keeps the previous file
    for s, ts in summary.items():
        for n, v in ts.items():
            print(
                f"{s:8s} {n:90s} {v['successes']:3d}/{v['episodes']:3d} longest {v['longest']} "
                f"median {v['median']} max_steps {tasks.TASKS[n].max_steps}"
            )


if __name__ == "__main__":
    raise SystemExit(main())
