"""Data benchmarks (issue 5; figures go to docs/DATA.md).

    python -m bench.data loader  [--tasks 10 --demos 10 --frames 120 --size 64 --batch 32]
    python -m bench.data collect [--suite goal --tasks-n 2 --episodes 4 --image-size 64]

loader: batches/s of `LiberoDataset.get_batch` on random frames (as train.py draws them) at the
mini shape (batch 32, 64x64, T = 8) on a synthetic dataset written in our layout (gzip-1 images
like collection writes), in "memory" mode and in "stream" mode (cache budget forced small);
median over repeats. The train step's time is measured elsewhere (SPEC §9: ~400 ms per step for a
d=128 4-layer transformer at batch 32, i.e. ~2.5 steps/s): the loader must deliver more
batches/s than that.

collect: a scaled-down real `leevla_jax.data.collection.collect_suite` run (10 demos per task; the JSON says
`scaled_down`), extrapolated to 50 demos per task: compile once + the rest scaled linearly.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

import numpy as np

from envs.xla import set_mjx_flag  # noqa: E402
from leevla_jax import fileio

set_mjx_flag()  # same flag as the tests (SPEC §9), before JAX initializes (collect section)


def _synthetic_demo(rng, T, hw):
    """Smooth, shaded-looking images (they compress like our renders) + random low-dim."""
    yy, xx = np.mgrid[0:hw, 0:hw]
    base = np.stack([yy * 2, xx * 2, (yy + xx)], -1).astype(np.int64)
    shift = np.cumsum(rng.integers(-1, 2, size=(T, 1, 1, 1)), axis=0)
    img = ((base[None] + shift) % 256).astype(np.uint8)
    return {
        "obs/agentview_rgb": img,
        "obs/eye_in_hand_rgb": img[:, ::-1].copy(),
        "obs/ee_pos": rng.normal(size=(T, 3)),
        "obs/ee_ori": rng.normal(size=(T, 3)),
        "obs/gripper_states": rng.uniform(0, 0.04, size=(T, 2)),
        "obs/joint_states": rng.normal(size=(T, 6)),
        "actions": rng.uniform(-1, 1, size=(T, 7)),
    }


def bench_loader(args) -> dict:
    from leevla_jax.data import LiberoDataset, LoaderConfig, write_task_file

    rng = np.random.default_rng(0)
    root = tempfile.mkdtemp(prefix="bench_data_")
    t0 = time.perf_counter()
    for k in range(args.tasks):
        demos = [
            _synthetic_demo(
                rng, int(rng.integers(args.frames // 2, args.frames * 3 // 2)), args.size
            )
            for _ in range(args.demos)
        ]
        write_task_file(
            os.path.join(root, f"task{k}_demo.hdf5"),
            demos,
            language_instruction=f"do task number {k}",
            env_name=f"task{k}",
        )
    write_s = time.perf_counter() - t0
    disk = sum(os.path.getsize(os.path.join(root, f)) for f in os.listdir(root))
    out = {
        "dataset": {
            "tasks": args.tasks,
            "demos_per_task": args.demos,
            "image": args.size,
            "write_s": round(write_s, 2),
            "disk_MB": round(disk / 2**20, 1),
        },
        "batch": args.batch,
        "chunk": 8,
        "results": {},
    }
    frame_bytes = 2 * args.size * args.size * 3
    for mode, cache in (("memory", 8 << 30), ("stream", args.stream_cache_mb << 20)):
        t0 = time.perf_counter()
        ds = LiberoDataset(root, LoaderConfig(image_size=args.size, cache_bytes=cache))
        init_s = time.perf_counter() - t0
        assert ds.mode == mode, (ds.mode, mode)
        rates = []  # random frames per batch, as train.py's step-seeded draw (make_batches)
        for rep in range(args.repeats):
            r = np.random.default_rng(rep)
            ds.get_batch(np.sort(r.choice(ds.num_frames, args.batch)))  # warm caches
            t0 = time.perf_counter()
            for _ in range(args.steps):
                ds.get_batch(np.sort(r.choice(ds.num_frames, args.batch)))
            rates.append(args.steps / (time.perf_counter() - t0))
        out["dataset"]["frames"] = ds.num_frames
        out["dataset"]["image_MB_in_memory"] = round(ds.num_frames * frame_bytes / 2**20, 1)
        out["results"][mode] = {
            "batches_per_s": round(statistics.median(rates), 1),
            "all": [round(r, 1) for r in rates],
            "init_s": round(init_s, 2),
            "cache_MB": cache >> 20,
        }
    return out


def bench_collect(args) -> dict:
    """A scaled-down real collection (`--episodes` per task over the suite), extrapolated to
    `--target-demos` per task: compile (first reset + first segment + first render call, paid
    once) + the rest of the measured time scaled linearly in demos. Slightly pessimistic: the
    small run's tail (slots idle while the last stragglers finish) is scaled up too."""
    import envs
    from leevla_jax.data import collection

    tasks = envs.SUITES[args.suite][: args.tasks_n] if args.tasks_n else envs.SUITES[args.suite]
    root = tempfile.mkdtemp(prefix="bench_collect_")
    t0 = time.perf_counter()
    summary = collection.collect_suite(
        args.suite,
        args.episodes,
        root,
        seed=0,
        image_size=args.image_size,
        tasks=tasks,
        progress=True,
        batch=args.batch,
    )
    total = time.perf_counter() - t0
    j = summary.to_json()
    tm = summary.timings[0]
    phys_rate = tm["env_steps"] / tm["segment_s"] if tm["segment_s"] else float("nan")
    render_rate = tm["frames_rendered"] / tm["render_s"] if tm["render_s"] else float("nan")
    compile_s = sum(tm[k] or 0.0 for k in ("reset_first_s", "segment_first_s", "render_first_s"))
    scale = args.target_demos / args.episodes * len(envs.SUITES[args.suite]) / len(tasks)
    est = compile_s + (total - compile_s) * scale
    return {
        "scaled_down": True,
        "suite": args.suite,
        "tasks": tasks,
        "episodes_per_task": args.episodes,
        "image_size": args.image_size,
        "measured_total_s": round(total, 1),
        "measured": {
            "compile_and_first_calls_s": round(compile_s, 1),
            "batch": tm["batch"],
            "rollout_s": round(tm["rollout_s"], 1),
            "physics_env_steps_per_s": round(phys_rate, 1),
            "render_frames_per_s(2 views)": round(render_rate, 1),
            "expert_success_rate": j["expert_success_rate"],
            "frames": j["frames"],
            "demos": j["episodes"],
            "attempts": j["attempts"],
        },
        "summary": j,
        "extrapolated": {
            "demos_per_task": args.target_demos,
            "tasks": len(envs.SUITES[args.suite]),
            "total_s": round(est),
        },
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("section", choices=("loader", "collect"))
    p.add_argument("--tasks", type=int, default=10)
    p.add_argument("--demos", type=int, default=10)
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--batch", type=int, default=None)
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--stream-cache-mb", type=int, default=64)
    p.add_argument("--suite", default="goal")
    p.add_argument("--tasks-n", type=int, default=0, help="first N tasks of the suite (0 = all)")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--target-demos", type=int, default=50)
    p.add_argument("--image-size", type=int, default=64)
    p.add_argument("--out", default=None, help="write the JSON here too")
    args = p.parse_args()
    if args.section == "loader":
        args.batch = args.batch or 32
        res = bench_loader(args)
    else:
        res = bench_collect(args)
    text = json.dumps(res, indent=1)
    print(text)
    if args.out:
        fileio.write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
