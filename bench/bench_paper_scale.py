"""mini-paper (LEEVLA-mini's shapes: Qwen2.5-0.5B backbone + DINOv2-L/14-reg4 + SigLIP-SO400M/14
fused at 224 px) on this CPU: inference latency / memory and training forward+backward step
time / memory at batch 1-2 (SPEC §3, §10; docs/PRETRAINED.md).

    nice -n 5 python bench/bench_paper_scale.py --depths 1,2 --batch-sizes 1,2
    nice -n 5 python bench/bench_paper_scale.py --depths full --phases infer   # fits here
    python bench/bench_paper_scale.py --depths full --phases grad --compile-only
    python bench/bench_paper_scale.py --depths full --batch-sizes 1,2      # accelerators

The full model's programs (24 + 23 + 26 unrolled blocks, 1.25 B parameters) took more than 6
minutes just to compile the parameter initialization on the shared 2-core machine, and a
full fine-tuning step needs params + grads + 2 AdamW moments + target = 23 GB in float32, more
than its 24 GB. So by default the script measures the paper's WIDTHS and TOKEN COUNTS (224 px,
2 x 256 patches, d0 = 2176, d = 896, 14/2 heads, FFN 4864, vocabulary 151,936) at reduced DEPTH
k (k backbone layers, k DINOv2 and k SigLIP blocks before the features) for k in --depths,
and extrapolates linearly in the depth to the published one (each stack's cost per block is
nearly the same: ~13-17 GFLOP per block and image pair / sequence). Everything else (projector,
embeddings, proprio, action head, the 2-layer decoder, k-means, losses) is at full size.

Per depth and batch size, one JSON line:
  infer  Policy forward (E_v on both views, projector, backbone, action head), batch 1.
  grad   loss + gradients of ALL parameters (full fine-tuning, the whole LEEVLA loss: decoder,
         k-means, P2P, MC; target encoder = the online towers' buffers, i.e. the frozen
         pretrained target at step 0). AdamW's update is not included.
  fields: compile_s, median seconds over --repeats, XLA's peak buffer bytes of the call
  (arguments + outputs + temporaries), XLA's FLOP count, parameter count, load average.
Random weights (numpy, no compile): the cost does not depend on their values.
"""

import argparse
import dataclasses
import json
import os
import resource
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from envs.xla import set_mjx_flag  # noqa: E402  (SPEC §9: before JAX starts its backend)

set_mjx_flag()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from bench.common import machine  # noqa: E402
from leevla_jax.config import TRAIN_DEFAULTS, get_scale  # noqa: E402
from leevla_jax.model import LEEVLA, abstract_params, count, inference_params  # noqa: E402
from leevla_jax.training.step import make_loss_fn  # noqa: E402

PAPER = {
    "LEEVLA-mini": {"infer_gb": 5.088, "infer_ms": 48.61},
    "LEEVLA-large": {"infer_gb": 15.639, "infer_ms": 124.36},
    "OpenVLA-OFT": {"infer_gb": 15.639, "infer_ms": 124.03},
}


def at_depth(cfg, k):
    """The scale with k backbone layers and k feature blocks per tower (k=None: as is)."""
    if k is None:
        return cfg
    towers = tuple(
        dataclasses.replace(t, layers=k + 1, feature_layers=k) for t in cfg.vision.towers
    )
    return dataclasses.replace(
        cfg,
        name=f"{cfg.name}-depth{k}",
        backbone=dataclasses.replace(cfg.backbone, layers=k),
        vision=dataclasses.replace(cfg.vision, towers=towers),
    )


def random_params(cfg, seed=0):
    """N(0, 0.02) kernels / embeddings, unit norm scales, zero biases (numpy, no compile)."""
    rng = np.random.default_rng(seed)

    def leaf(path, x):
        name = str(getattr(path[-1], "key", path[-1]))
        if name == "scale" or name.startswith("ls"):
            return jnp.ones(x.shape, x.dtype)
        if name == "bias":
            return jnp.zeros(x.shape, x.dtype)
        return jnp.asarray(rng.standard_normal(x.shape, np.float32) * 0.02)

    return jax.tree_util.tree_map_with_path(leaf, abstract_params(cfg))


def make_batch(cfg, b: int, m: int, rng):
    s = cfg.image_size
    img = lambda: rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
    mask = np.ones((b, m), bool)
    mask[:, m * 3 // 4 :] = False
    return {
        "agentview_rgb": img(),
        "eye_in_hand_rgb": img(),
        "future_agentview_rgb": img(),
        "future_eye_in_hand_rgb": img(),
        "proprio": rng.uniform(-1, 1, (b, 8)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (b, cfg.chunk, cfg.action_dim)).astype(np.float32),
        "action_mask": np.ones((b, cfg.chunk), bool),
        "tokens": rng.integers(1, min(1000, cfg.backbone.vocab), (b, m)).astype(np.int32),
        "token_mask": mask,
    }


def peak_bytes(compiled) -> int:
    """XLA's buffer-assignment peak of one call: arguments + outputs + temporaries."""
    m = compiled.memory_analysis()
    return int(
        m.argument_size_in_bytes
        + m.output_size_in_bytes
        + m.temp_size_in_bytes
        - m.alias_size_in_bytes
    )


def gflop(compiled) -> float:
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    return round(float(cost.get("flops", float("nan"))) / 1e9, 1)


def measure(fn, args, repeats):
    """repeats = 0: compile only (args may be ShapeDtypeStructs: nothing allocated)."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    median = round(float(np.median(times)), 3) if times else None
    return out, {
        "compile_s": round(compile_s, 1),
        "median_s": median,
        "times_s": [round(t, 3) for t in times],
        "xla_peak_gib": round(peak_bytes(compiled) / 2**30, 3),
        "gflop": gflop(compiled),
    }


def emit(record):
    record.update(
        machine=machine(),
        load_avg=round(os.getloadavg()[0], 2),
        peak_rss_gib=round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20, 2),
    )
    print(json.dumps(record), flush=True)


def main(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--scale", default="mini-paper")
    p.add_argument("--depths", default="1,2", help="comma-separated k, or 'full'")
    p.add_argument("--batch-sizes", default="1,2", help="for the grad phase")
    p.add_argument("--phases", default="infer,grad")
    p.add_argument("--tokens", type=int, default=16, help="instruction length M")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument(
        "--compile-only",
        action="store_true",
        help="XLA's peak bytes and FLOPs without allocating or running anything",
    )
    args = p.parse_args(argv)
    if args.compile_only:
        args.repeats = 0
    base = get_scale(args.scale)
    tc = TRAIN_DEFAULTS.get(args.scale, TRAIN_DEFAULTS["mini-paper"])
    rng = np.random.default_rng(0)
    full_params = count(abstract_params(base))
    seen = {}
    for k in [None if d == "full" else int(d) for d in args.depths.split(",")]:
        cfg = at_depth(base, k)
        model = LEEVLA(cfg)
        loss_fn = make_loss_fn(cfg, tc)
        params = abstract_params(cfg) if args.compile_only else random_params(cfg)
        info = {
            "scale": args.scale,
            "depth": k or "full",
            "params": count(params),
            "full_scale_params": full_params,
            "tokens": args.tokens,
        }

        def infer(p, av, wr, pr, tok, msk):
            return model.apply({"params": p}, av, wr, pr, tok, msk)

        def grad(p, batch, key):
            (loss, metrics), g = jax.value_and_grad(loss_fn, has_aux=True)(
                p, p["vision"], batch, key
            )
            return loss, metrics, g

        if "infer" in args.phases:
            bt = make_batch(cfg, 1, args.tokens, rng)
            out, r = measure(
                infer,
                (
                    inference_params(params),
                    bt["agentview_rgb"],
                    bt["eye_in_hand_rgb"],
                    bt["proprio"],
                    bt["tokens"],
                    bt["token_mask"],
                ),
                args.repeats,
            )
            seen[("infer", 1, k)] = r
            emit(
                {
                    "phase": "infer",
                    "batch": 1,
                    **info,
                    **r,
                    "paper": PAPER,
                    "finite": None if out is None else bool(jnp.all(jnp.isfinite(out))),
                }
            )
        if "grad" in args.phases:
            for b in [int(x) for x in args.batch_sizes.split(",")]:
                bt = make_batch(cfg, b, args.tokens, rng)
                out, r = measure(grad, (params, bt, jax.random.key(1)), args.repeats)
                seen[("grad", b, k)] = r
                if out is None:
                    emit({"phase": "grad", "batch": b, **info, **r})
                    continue
                _, metrics, g = out
                emit(
                    {
                        "phase": "grad",
                        "batch": b,
                        **info,
                        **r,
                        "metrics": {k_: round(float(v), 4) for k_, v in metrics.items()},
                        "finite": bool(
                            all(
                                bool(jnp.all(jnp.isfinite(x))) for x in jax.tree_util.tree_leaves(g)
                            )
                        ),
                    }
                )
                del g, out
        del params
    extrapolate(base, seen)
    return 0


def extrapolate(base, seen):
    """Depth 1 and 2 measured -> the published depth, linearly: x(full) = x(1) + (x(2) - x(1))
    * extra, extra = mean over the three stacks of (published depth - 1) (23 backbone layers,
    22 DINOv2 and 25 SigLIP blocks more for mini-paper). Time from the FLOPs at the rate the
    depth-2 run achieved (the load of a shared machine moves single timings)."""
    depths = [base.backbone.layers] + [t.used_layers for t in base.vision.towers]
    extra = float(np.mean([d - 1 for d in depths]))
    for (phase, b, k), r1 in sorted(seen.items(), key=str):
        r2 = seen.get((phase, b, 2))
        if k != 1 or r2 is None or r2["median_s"] is None:
            continue
        lin = lambda key: r1[key] + (r2[key] - r1[key]) * extra
        rate = r2["gflop"] / r2["median_s"]
        emit(
            {
                "phase": f"{phase}-extrapolated",
                "batch": b,
                "scale": base.name,
                "extra_depth": round(extra, 2),
                "gflop": round(lin("gflop"), 1),
                "xla_peak_gib": round(lin("xla_peak_gib"), 2),
                "gflop_per_s_measured": round(rate, 1),
                "est_s_at_measured_rate": round(lin("gflop") / rate, 1),
            }
        )


if __name__ == "__main__":
    sys.exit(main())
