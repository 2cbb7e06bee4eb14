"""Train step: JAX (jitted) vs PyTorch eager on the same `mini` model and the same batch.

    python -m bench.torch_train_step [--scale mini] [--batch-size 16] [--tokens 48] [--repeats 5]
                                     [--torch-threads 1,2]
                                     [--variants full,action-only] [--json OUT]
                                     [--cpu-devices N]

The PyTorch side is the parity mirror `tests/torch_mirror` (docs/parity.md: an independent
functional PyTorch LEEVLA, checked against the golden vectors), loaded with the JAX model's
initial parameters. One step = forward + backward + global-norm clipping + AdamW (warmup-cosine
learning rate, weight decay on matrices only, as `training.state.make_optimizer`) + the EMA
update of the target encoder, in both. Variants:

  full         the whole training loss (SPEC §6): L_action + λ2 L_P2P + λ3 L_MC with the EMA
               target encoder on t and t+T, k-means + P2P order, Future Feature Decoder, DPP/SDG
               (the mirror's `training_losses`; it loops over the samples for k-means, the P2P
               order and the losses, as SPEC §2's one-sample functions are written).
  action-only  the OFT baseline (ablation: no P2P, MC, DPP, SDG): E_v, P, backbone and action
               head, masked L1 only; no per-sample loops on either side.

Augmentation is off in both (the mirror has none), so both see exactly the same images.
Median (min–max) over `--repeats` timed steps after warm-up (JAX: compile excluded, reported
separately); the ratio torch / JAX is taken in the same run. torch is timed with 1 intra-op
thread and with its default (= the cores); the headline uses the faster (on the loaded shared
machine a 2-thread OpenMP team was ~10x slower than 1 thread). JAX uses its default CPU client,
or with `--cpu-devices N` the CPU split into N devices and the step data parallel over them
(train.py's `--cpu-devices`, mini's default 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import math
import os
import pathlib
import statistics
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
if "--mjx-flag" in sys.argv:  # train.py trains without it (envs/xla.py); before JAX initializes
    from envs.xla import set_mjx_flag

    set_mjx_flag()

import jax  # noqa: E402
import numpy as np  # noqa: E402

from bench.bench_train_step import make_batch, time_jax_train_step  # noqa: E402
from leevla_jax import fileio  # noqa: E402
from leevla_jax.config import (
    TRAIN_DEFAULTS,
    config_to_dict,
    flat_train_dict,
    get_scale,  # noqa: E402
    with_ablations,
)
from leevla_jax.model import param_counts  # noqa: E402
from leevla_jax.reference.golden_model import flatten  # noqa: E402
from leevla_jax.training.sharding import make_run_mesh, mesh_size, split_cpu  # noqa: E402

ACTION_ONLY = ("p2p", "mc", "dpp", "sdg")
VARIANTS = {"full": (), "action-only": ACTION_ONLY}


def load_mirror():
    """The PyTorch mirror package from tests/torch_mirror (imported by path, under its own name,
    so that no other top-level `tests` package can shadow it)."""
    name = "leevla_torch_mirror"
    if name in sys.modules:
        return sys.modules[name]
    folder = ROOT / "tests" / "torch_mirror"
    spec = importlib.util.spec_from_file_location(
        name, folder / "__init__.py", submodule_search_locations=[str(folder)]
    )
    if spec is None or not (folder / "__init__.py").is_file():
        raise ImportError(f"PyTorch mirror not found at {folder}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


class TorchTrainStep:
    """One eager PyTorch training step of the mirror model.

    params: {flat key: array} of the JAX model (`flatten(state.params)`), target: {flat key:
    array} of the EMA target encoder (keys without the "target_vision." prefix)."""

    def __init__(self, params: dict, target: dict, model_cfg, train_cfg):
        import torch

        self.torch = torch
        self.mirror = load_mirror()
        self.cfg = config_to_dict(model_cfg)
        self.tc = train_cfg
        self.train = flat_train_dict(train_cfg)
        self.params = {
            k: torch.tensor(np.asarray(v, np.float32), requires_grad=True)
            for k, v in params.items()
        }
        self.target = {
            "target_vision." + k: torch.tensor(np.asarray(v, np.float32)) for k, v in target.items()
        }
        decay = [p for p in self.params.values() if p.ndim >= 2]
        no_decay = [p for p in self.params.values() if p.ndim < 2]
        self.opt = torch.optim.AdamW(
            [
                {"params": decay, "weight_decay": train_cfg.weight_decay},
                {"params": no_decay, "weight_decay": 0.0},
            ],
            lr=train_cfg.lr,
            betas=(train_cfg.b1, train_cfg.b2),
            eps=1e-8,
        )
        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, self._lr_factor)
        self.vision_keys = [k for k in self.params if k.startswith("vision.")]

    def _lr_factor(self, step):
        """optax.warmup_cosine_decay_schedule(0, lr, warmup, steps, lr * end) / lr."""
        tc = self.tc
        warm, total = max(tc.warmup_steps, 1), max(tc.steps, tc.warmup_steps + 1)
        if step < warm:
            return step / warm
        t = min(step - warm, total - warm) / (total - warm)
        return tc.end_lr_fraction + (1 - tc.end_lr_fraction) * 0.5 * (1 + math.cos(math.pi * t))

    def batch(self, np_batch):
        return {k: self.torch.from_numpy(np.asarray(v)) for k, v in np_batch.items()}

    def loss(self, batch, uniforms):
        model = self.mirror.build_model({**self.params, **self.target}, self.cfg)
        if self.tc.use_decoder:
            return model.training_losses(batch, uniforms, self.train)["loss"]
        actions = model.policy(
            batch["agentview_rgb"],
            batch["eye_in_hand_rgb"],
            batch["proprio"],
            batch["tokens"],
            batch["token_mask"],
        )
        mask = batch["action_mask"].bool()
        target = batch["actions"].float()
        return self.torch.stack(
            [self.mirror.action_l1(actions[i], target[i], mask[i]) for i in range(actions.shape[0])]
        ).mean()

    def step(self, batch, uniforms):
        torch = self.torch
        loss = self.loss(batch, uniforms)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(list(self.params.values()), self.tc.grad_clip)
        self.opt.step()
        self.sched.step()
        with torch.no_grad():  # EMA target encoder: t <- d t + (1 - d) online
            for k in self.vision_keys:
                self.target["target_" + k].lerp_(self.params[k], 1.0 - self.tc.ema_decay)
        return float(loss.detach())


def _stats_ms(times):
    ms = [t * 1e3 for t in times]
    return {
        "median_ms": statistics.median(ms),
        "min_ms": min(ms),
        "max_ms": max(ms),
        "repeats": len(ms),
        "all_ms": [round(x, 1) for x in ms],
    }


def bench_variant(
    variant: str,
    scale: str = "mini",
    batch_size: int = 16,
    tokens: int = 48,
    repeats: int = 5,
    warmup: int = 1,
    torch_threads=None,
) -> dict:
    """torch_threads: intra-op thread counts to time (default: 1 and torch's default); the
    headline torch figure is the fastest of them (on a loaded machine a 2-thread OpenMP team
    can lose far more to descheduled threads than it gains)."""
    import torch

    mc = get_scale(scale)
    tc = dataclasses.replace(
        with_ablations(TRAIN_DEFAULTS.get(scale, TRAIN_DEFAULTS["mini"]), list(VARIANTS[variant])),
        augment=False,
    )
    np_batch = make_batch(mc, batch_size, tokens)
    from leevla_jax.training import create_train_state

    init = create_train_state(mc, tc, jax.random.key(0))
    # torch starts from the same initial parameters as JAX
    ts = TorchTrainStep(
        flatten(jax.device_get(init.params)), flatten(jax.device_get(init.target_params)), mc, tc
    )
    mesh = make_run_mesh("auto")  # data parallel when --cpu-devices split the CPU
    jr = time_jax_train_step(mc, tc, np_batch, repeats, state=init, mesh=mesh)
    batch = ts.batch(np_batch)
    trials = 2 + int(
        math.log(tc.aux.num_clusters)
    )  # k-means++ local trials (scikit-learn's default)
    gen = torch.Generator().manual_seed(0)
    uniforms = lambda: torch.rand(batch_size, tc.aux.num_clusters, trials, generator=gen)
    default_threads = torch.get_num_threads()
    threads = sorted(set(torch_threads or (1, default_threads)))
    first_loss = ts.step(batch, uniforms())  # same params + batch as JAX's first step
    for _ in range(warmup - 1):
        ts.step(batch, uniforms())
    per_threads = {}
    try:
        for n in threads:
            torch.set_num_threads(n)
            times = []
            for _ in range(repeats):
                u = uniforms()
                t0 = time.perf_counter()
                ts.step(batch, u)
                times.append(time.perf_counter() - t0)
            per_threads[n] = _stats_ms(times)
    finally:
        torch.set_num_threads(default_threads)
    best = min(per_threads, key=lambda n: per_threads[n]["median_ms"])
    j, t = _stats_ms(jr["times_s"]), dict(per_threads[best], threads=best)
    return {
        "variant": variant,
        "scale": scale,
        "batch_size": batch_size,
        "tokens": tokens,
        "ablate": list(VARIANTS[variant]),
        "augment": False,
        "params": param_counts(mc)["total"],
        "gflop_per_step_xla": jr["gflop_per_step"],
        "jax": dict(j, compile_s=jr["compile_s"]),
        "torch": t,
        "torch_by_threads": {str(n): r for n, r in per_threads.items()},
        "torch_over_jax": t["median_ms"] / j["median_ms"],
        "torch_over_jax_by_threads": {
            str(n): r["median_ms"] / j["median_ms"] for n, r in per_threads.items()
        },
        # Same model check: equal up to float32 rounding for action-only (deterministic);
        # the full loss differs a little (k-means seeding uniforms are drawn differently).
        "first_step_loss": {"jax": jr["first_metrics"]["loss"], "torch": first_loss},
        "torch_threads": best,
        "torch_default_threads": default_threads,
        "torch_version": torch.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "jax_devices": mesh_size(mesh),
    }


def bench_torch_vs_jax(variants=("full", "action-only"), **kw) -> dict:
    return {v: bench_variant(v, **kw) for v in variants}


def markdown(res: dict) -> str:
    f = lambda d: f"{d['median_ms']:.0f} ({d['min_ms']:.0f}–{d['max_ms']:.0f})"
    lines = [
        "| variant | batch | JAX jit ms/step | PyTorch eager ms/step (threads) | torch / JAX | JAX compile s |",
        "|---|---|---|---|---|---|",
    ]
    for v, r in res.items():
        by = r.get("torch_by_threads", {str(r["torch_threads"]): r["torch"]})
        for n, t in by.items():
            ratio = t["median_ms"] / r["jax"]["median_ms"]
            best = int(n) == r["torch_threads"]
            lines.append(
                f"| {v} | {r['batch_size']} | {f(r['jax'])} | {f(t)} ({n}) | "
                + (f"**{ratio:.2f}×** | " if best else f"{ratio:.2f}× | ")
                + f"{r['jax']['compile_s']:.0f} |"
            )
    any_r = next(iter(res.values()))
    lines.append(
        f"\n`{any_r['scale']}` model, {any_r['params'] / 1e6:.2f} M parameters, "
        f"{any_r['tokens']} language tokens, no augmentation; torch {any_r['torch_version']} "
        "(bold: its fastest thread count, the headline ratio); one JAX timing per variant, "
        f"on {any_r.get('jax_devices', 1)} JAX device(s)."
    )
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", default="mini")
    ap.add_argument("--batch-size", type=int, default=TRAIN_DEFAULTS["mini"].batch_size)
    ap.add_argument("--tokens", type=int, default=48)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--variants", default="full,action-only")
    ap.add_argument(
        "--torch-threads",
        default=None,
        help="comma-separated intra-op thread counts (default: 1 and torch's default)",
    )
    ap.add_argument("--json", default=None)
    ap.add_argument("--mjx-flag", action="store_true", help="JAX under the MJX XLA flag")
    ap.add_argument("--cpu-devices", type=int, default=1, help="JAX CPU devices")
    a = ap.parse_args(argv)
    split_cpu(a.cpu_devices)  # before JAX's first operation
    variants = a.variants.split(",")
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"--variants: unknown {unknown}; valid: {sorted(VARIANTS)}")
    res = bench_torch_vs_jax(
        variants,
        scale=a.scale,
        batch_size=a.batch_size,
        tokens=a.tokens,
        repeats=a.repeats,
        torch_threads=[int(n) for n in a.torch_threads.split(",")] if a.torch_threads else None,
    )
    print(markdown(res))
    if a.json:
        fileio.write_json(a.json, res, sort_keys=False)
    return res


if __name__ == "__main__":
    main()
