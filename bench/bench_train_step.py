"""Time the LEEVLA train step at a scale (median over repeats; compile excluded).

    python bench/bench_train_step.py --scale mini --batch-size 32 --tokens 48 --repeats 5
    python bench/bench_train_step.py --scale mini --ablate p2p mc   # decoder/target/k-means off
    python bench/bench_train_step.py --model-config RUN/config.json --json OUT.json
    ... --mjx-flag   # under the MJX XLA flag (train.py trains without it: envs/xla.py)

Prints one JSON line: compile_s, step_ms (median), samples_per_s, peak_rss_mb, params.
Random uint8 images and actions (the step's cost does not depend on the data).
`make_batch` and `time_jax_train_step` are reused by bench/torch_train_step.py and `python -m bench`.
"""

import argparse
import json
import os
import resource
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
if "--mjx-flag" in sys.argv:  # before JAX initializes (envs/xla.py)
    from envs.xla import set_mjx_flag

    set_mjx_flag()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from leevla_jax import fileio  # noqa: E402
from leevla_jax.config import (
    TRAIN_DEFAULTS,
    get_scale,
    model_config_from_file,  # noqa: E402
    with_ablations,
)
from leevla_jax.model import param_counts  # noqa: E402
from leevla_jax.training import create_train_state, make_train_step  # noqa: E402
from leevla_jax.training import sharding as shd  # noqa: E402


def make_batch(mc, batch_size: int, num_tokens: int, seed: int = 0) -> dict:
    """A random training batch (leevla_jax.data.BATCH_KEYS) as NumPy arrays: uint8 images
    [B, S, S, 3], proprio [B, 8], actions [B, T, F], tokens [B, M] (last third padded)."""
    rng = np.random.default_rng(seed)
    b, s = batch_size, mc.image_size
    img = lambda: rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
    tokens = rng.integers(1, 257, (b, num_tokens)).astype(np.int32)
    mask = np.ones((b, num_tokens), bool)
    mask[:, num_tokens * 2 // 3 :] = False
    return {
        "agentview_rgb": img(),
        "eye_in_hand_rgb": img(),
        "future_agentview_rgb": img(),
        "future_eye_in_hand_rgb": img(),
        "proprio": rng.uniform(-1, 1, (b, 8)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (b, mc.chunk, mc.action_dim)).astype(np.float32),
        "action_mask": np.ones((b, mc.chunk), bool),
        "tokens": tokens,
        "token_mask": mask,
    }


def placed_train_step(mc, tc, state, batch: dict, mesh=None):
    """-> (jitted step, state, batch) on one device, or data parallel over a 1-D `mesh` (state
    replicated, batch split: training/loop.py's `--mesh data`)."""
    if mesh is None:
        return make_train_step(mc, tc), state, batch
    shd.check_divisible(int(np.shape(batch["actions"])[0]), mesh)
    step = shd.shard_train_step(make_train_step(mc, tc, jit=False), mesh)
    return step, shd.replicate(state, mesh), shd.shard_batch(batch, mesh)


def time_jax_train_step(mc, tc, batch, repeats: int, seed: int = 0, state=None, mesh=None) -> dict:
    """Compile + `repeats` timed calls of the jitted train step (state threaded through, as in
    training; data parallel over `mesh` when given). Returns {"compile_s", "times_s": [...],
    "first_metrics" (of the first step), "gflop_per_step", "state"}."""
    state = create_train_state(mc, tc, jax.random.key(seed)) if state is None else state
    step, state, batch = placed_train_step(mc, tc, state, batch, mesh)
    t = time.perf_counter()
    # jit reuses this executable for the calls below (so time the compile here)
    cost = step.lower(state, batch, jax.random.key(0)).compile().cost_analysis()
    compile_s = time.perf_counter() - t
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    state, m = step(state, batch, jax.random.key(0))
    jax.block_until_ready(m)
    first = {k: float(v) for k, v in jax.device_get(m).items()}
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        state, m = step(state, batch, jax.random.key(i + 1))
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
    return {
        "compile_s": compile_s,
        "times_s": times,
        "first_metrics": first,
        "gflop_per_step": float((cost or {}).get("flops", 0.0)) / 1e9,
        "state": state,
    }


def bench_train_step(
    scale="mini", batch_size=32, tokens=48, repeats=5, ablate=(), model_cfg=None
) -> dict:
    mc = get_scale(scale) if model_cfg is None else model_cfg
    tc = with_ablations(TRAIN_DEFAULTS.get(scale, TRAIN_DEFAULTS["mini"]), list(ablate))
    r = time_jax_train_step(mc, tc, make_batch(mc, batch_size, tokens), repeats)
    times = r["times_s"]
    med = float(np.median(times))
    return {
        "scale": scale,
        "batch_size": batch_size,
        "tokens": tokens,
        "ablate": list(ablate),
        "compile_s": round(r["compile_s"], 2),
        "step_ms": round(med * 1000, 1),
        "step_ms_all": [round(x * 1000, 1) for x in times],
        "samples_per_s": round(batch_size / med, 1),
        "gflop_per_step": round(r["gflop_per_step"], 2),
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024,
        "params": param_counts(mc)["total"],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "load_avg_1m": os.getloadavg()[0],
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", default="mini")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--tokens", type=int, default=48)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ablate", nargs="*", default=[])
    ap.add_argument("--model-config", default=None, help="ModelConfig JSON (a run's config.json)")
    ap.add_argument("--mjx-flag", action="store_true", help="time under the MJX XLA flag")
    ap.add_argument("--json", default=None, help="also write the result here")
    a = ap.parse_args()
    mc = model_config_from_file(a.model_config) if a.model_config else None
    result = bench_train_step(a.scale, a.batch_size, a.tokens, a.repeats, a.ablate, mc)
    print(json.dumps(result))
    if a.json:
        fileio.write_json(a.json, result)


if __name__ == "__main__":
    main()
