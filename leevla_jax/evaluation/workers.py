"""Process-level parallelism of evaluation (`python eval.py --workers N`, default min(2, cores)).

One MJX rollout under XLA CPU keeps about one of this machine's 2 cores busy (the vmapped while
loop of the physics runs on one thread; docs/EVALUATION.md), so a suite's episode table is split
over N child processes: worker w evaluates every task's episodes e with e % N == w, every seed
(`evaluator.evaluate_suite(shard=(w, N))`), so each worker gets an equal share of every task
whatever the policy solves. Each child is `python -m leevla_jax.evaluation.workers SPEC.json`: it
loads the same checkpoint step, runs its shard and writes its `SuiteOutcome` as JSON and its
videos as mp4 files (named by episode) in its own folder; the parent merges the outcomes and
moves the videos into the evaluation's folder. An episode's initial state and act keys depend on
its task, seed and index only (protocol.py, rollout.py), so its outcome is the single-process
one up to the last-bit rounding of another compiled batch composition (docs/EVALUATION.md,
"Worker processes").
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import tempfile
import time

import numpy as np

from leevla_jax import fileio
from leevla_jax.data import workers as procs
from leevla_jax.evaluation.evaluator import SuiteOutcome
from leevla_jax.evaluation.protocol import EvalProtocol

OUTCOME_FILE = "outcome.json"


def outcome_to_json(outcome: SuiteOutcome) -> dict:
    """A SuiteOutcome without its videos (those go to mp4 files) -> a JSON-able dict."""
    return {
        "suite": outcome.suite,
        "tasks": list(outcome.tasks),
        "instructions": list(outcome.instructions),
        "success": outcome.success.astype(int).tolist(),
        "success_step": outcome.success_step.tolist(),
        "diverged": outcome.diverged.astype(int).tolist(),
        "final_qpos": outcome.final_qpos.tolist(),
        "seconds": outcome.seconds,
    }


def outcome_from_json(d: dict) -> SuiteOutcome:
    return SuiteOutcome(
        d["suite"],
        list(d["tasks"]),
        list(d["instructions"]),
        np.asarray(d["success"], bool),
        np.asarray(d["success_step"], np.int32),
        np.asarray(d["diverged"], bool),
        np.asarray(d["final_qpos"], np.float32),
        float(d["seconds"]),
    )


def merge_outcomes(parts: list[SuiteOutcome], seconds: float) -> SuiteOutcome:
    """The outcomes of shards (w, n), w = 0..n-1 in that order, of one suite, task list and
    protocol -> the whole table, episode e taken from part e % n; `seconds`: the parallel wall
    time."""
    first, n = parts[0], len(parts)
    for w, p in enumerate(parts):
        if (p.suite, p.tasks, p.success.shape) != (first.suite, first.tasks, first.success.shape):
            raise ValueError(
                f"merge_outcomes: shard {w} evaluated {p.suite!r} {p.tasks} {p.success.shape}, "
                f"shard 0 {first.suite!r} {first.tasks} {first.success.shape}"
            )
    owner = np.arange(first.success.shape[2]) % n  # [episodes]: the shard of each episode

    def merged(field):
        out = getattr(first, field).copy()  # [tasks, seeds, episodes, ...]
        for w, p in enumerate(parts):
            out[:, :, owner == w] = getattr(p, field)[:, :, owner == w]
        return out

    return SuiteOutcome(
        first.suite,
        list(first.tasks),
        list(first.instructions),
        merged("success"),
        merged("success_step"),
        merged("diverged"),
        merged("final_qpos"),
        seconds,
    )


def shards(episodes: int, workers: int) -> int:
    """How many worker processes an evaluation of `episodes` per task and seed uses: at most
    one per episode index (1: evaluate in this process)."""
    return max(1, min(workers, episodes))


def evaluate_suite_in_workers(
    run_path: str,
    step: int,
    weights: str,
    suite: str,
    tasks: list[str],
    protocol: EvalProtocol,
    workers: int,
    *,
    out_dir: str,
    videos_per_task: int,
) -> SuiteOutcome:
    """Evaluates `suite`'s `tasks` in `workers` child processes, shard (w, workers) each
    (module docstring), from checkpoint `step` of the run at `run_path` (its `weights`,
    trained_run.load_run); moves their videos to
    OUT_DIR/videos/SUITE/ and returns the merged outcome. A failed worker raises RuntimeError
    with its stderr's tail; nothing is moved then."""
    start = time.perf_counter()
    os.makedirs(out_dir, exist_ok=True)
    # Inside out_dir, so that the videos move with os.replace (one filesystem).
    with tempfile.TemporaryDirectory(prefix=".eval_workers_", dir=out_dir) as tmp:
        commands = []
        for w in range(workers):
            folder = os.path.join(tmp, f"w{w}")
            spec = {
                "checkpoint": run_path,
                "step": step,
                "weights": weights,
                "suite": suite,
                "tasks": tasks,
                "shard": [w, workers],
                "protocol": dataclasses.asdict(protocol),  # every field; seeds as a list
                "videos_per_task": videos_per_task,
                "out": folder,
            }
            fileio.write_json(os.path.join(folder, "spec.json"), spec)
            commands.append([sys.executable, "-m", __name__, os.path.join(folder, "spec.json")])
        print(
            f"eval {suite}: {workers} worker processes, episode e in worker e % {workers}",
            file=sys.stderr,
            flush=True,
        )
        with procs.terminate_on_sigterm():
            runs = procs.run_workers(commands, procs.worker_environ(os.environ))
        failed = [(w, r) for w, r in enumerate(runs) if r.returncode != 0]
        if failed:
            raise RuntimeError(
                "evaluation worker(s) failed: "
                + "; ".join(
                    f"worker {w} exit code {r.returncode}:\n" + procs.tail_lines(r.stderr_tail)
                    for w, r in failed
                )
            )
        outcomes = []
        for w in range(workers):
            with open(os.path.join(tmp, f"w{w}", OUTCOME_FILE)) as f:
                outcomes.append(outcome_from_json(json.load(f)))
        merged = merge_outcomes(outcomes, time.perf_counter() - start)
        for w in range(workers):
            src = os.path.join(tmp, f"w{w}", "videos", suite)
            if os.path.isdir(src):
                dst = os.path.join(out_dir, "videos", suite)
                os.makedirs(dst, exist_ok=True)
                for name in sorted(os.listdir(src)):
                    os.replace(os.path.join(src, name), os.path.join(dst, name))
    return merged


def run_worker(spec_path: str) -> None:
    """One worker: its shard of the spec's tasks through evaluator.evaluate_suite;
    OUT/outcome.json and OUT/videos/SUITE/<task>_<episode>.mp4."""
    from leevla_jax.evaluation import evaluator, report
    from leevla_jax.evaluation.trained_run import load_run

    with open(spec_path) as f:
        spec = json.load(f)
    run = load_run(spec["checkpoint"], spec["step"], spec["weights"])
    protocol = EvalProtocol(**{**spec["protocol"], "seeds": tuple(spec["protocol"]["seeds"])})
    size, shard = run.model_cfg.image_size, tuple(spec["shard"])
    outcome = evaluator.evaluate_suite(
        spec["suite"],
        run.controller_factory(),
        protocol,
        image_size=size,
        videos_per_task=spec["videos_per_task"],
        progress=False,
        envs_list=evaluator.make_suite_envs(spec["suite"], size, spec["tasks"]),
        shard=shard,
    )
    filmed = [
        e for e in evaluator.shard_episodes(protocol.episodes, shard) if e < spec["videos_per_task"]
    ]
    report.write_suite_videos(spec["out"], spec["suite"], outcome.videos, filmed)
    fileio.write_json(os.path.join(spec["out"], OUTCOME_FILE), outcome_to_json(outcome))


if __name__ == "__main__":
    from envs.xla import set_mjx_flag

    set_mjx_flag()  # before anything initializes JAX (worker_environ sets it too)
    run_worker(sys.argv[1])
