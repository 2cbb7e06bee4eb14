"""Time the LEEVLA train step at a scale (median over repeats; compile excluded).

    python bench/bench_train_step.py --scale mini --batch-size 32 --tokens 48 --repeats 5
    python bench/bench_train_step.py --scale mini --ablate p2p mc   # decoder/target/k-means off

Prints one JSON line: compile_s, step_ms (median), samples_per_s, peak_rss_mb, params.
Random uint8 images and actions (the step's cost does not depend on the data).
"""

import argparse
import json
import os
import resource
import sys
import time

if "--xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "")
                               + " --xla_cpu_use_fusion_emitters=false").strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from leevla_jax.config import TRAIN_DEFAULTS, get_scale, with_ablations  # noqa: E402
from leevla_jax.model import param_counts  # noqa: E402
from leevla_jax.training import create_train_state, make_train_step  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--scale", default="mini")
    ap.add_argument("--batch-size", type=int, default=32)
    ap.add_argument("--tokens", type=int, default=48)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ablate", nargs="*", default=[])
    a = ap.parse_args()
    mc = get_scale(a.scale)
    tc = with_ablations(TRAIN_DEFAULTS.get(a.scale, TRAIN_DEFAULTS["mini"]), a.ablate)
    rng = np.random.default_rng(0)
    b, s = a.batch_size, mc.image_size
    img = lambda: rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
    tokens = rng.integers(1, 257, (b, a.tokens)).astype(np.int32)
    mask = np.ones((b, a.tokens), bool)
    mask[:, a.tokens * 2 // 3:] = False
    batch = {"agentview_rgb": img(), "eye_in_hand_rgb": img(), "future_agentview_rgb": img(),
             "future_eye_in_hand_rgb": img(),
             "proprio": rng.uniform(-1, 1, (b, 8)).astype(np.float32),
             "actions": rng.uniform(-1, 1, (b, mc.chunk, mc.action_dim)).astype(np.float32),
             "action_mask": np.ones((b, mc.chunk), bool), "tokens": tokens, "token_mask": mask}
    state = create_train_state(mc, tc, jax.random.key(0))
    step = make_train_step(mc, tc)
    cost = step.lower(state, batch, jax.random.key(0)).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    t = time.perf_counter()
    state, m = step(state, batch, jax.random.key(0))
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t
    times = []
    for i in range(a.repeats):
        t = time.perf_counter()
        state, m = step(state, batch, jax.random.key(i + 1))
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t)
    med = float(np.median(times))
    print(json.dumps({"scale": a.scale, "batch_size": b, "tokens": a.tokens, "ablate": a.ablate,
                      "compile_s": round(compile_s, 2), "step_ms": round(med * 1000, 1),
                      "step_ms_all": [round(x * 1000, 1) for x in times],
                      "samples_per_s": round(b / med, 1),
                      "gflop_per_step": round(float(cost.get("flops", 0.0)) / 1e9, 2),
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024,
                      "params": param_counts(mc)["total"],
                      "load_avg_1m": os.getloadavg()[0]}))


if __name__ == "__main__":
    main()
