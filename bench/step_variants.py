"""Time several train-step variants interleaved in one process, so that their ratios are taken
in the same minutes (this machine's step time drifts ~1.3x within a quarter of an hour).

    python -m bench.step_variants --batch-size 16 --rounds 7 --steps 5 \
        --variant default \
        --variant aux8:aux_batch=8 \
        --variant s2:model=docs/s24_runs/s2.model.json \
        --variant oft:ablate=p2p,mc,dpp,sdg \
        --json OUT.json

A variant is NAME[:KEY=VALUE[;KEY=VALUE...]] with keys `model` (a ModelConfig JSON or a run's
config.json; default the scale's), `aux_batch` and `policy_ema` (the TrainConfig fields) and
`ablate` (comma-separated names for `with_ablations`) and `mesh` (`data`: the step
data-parallel over all JAX devices, as train.py's `--mesh data`; run with
`--cpu-devices N` to split the CPU into N devices, as train.py's `--cpu-devices`). Each variant is compiled once; then every round times
`--steps` steps of each variant in turn (the order rotates with the round). Prints one JSON:
per variant the median step (ms over all timed steps), samples/s, compile_s (the first call:
the compile and one step), and the ratio of its median to the first variant's median of the
same rounds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

import jax
import numpy as np

from bench.bench_train_step import make_batch, placed_train_step
from leevla_jax import fileio
from leevla_jax.config import TRAIN_DEFAULTS, get_scale, model_config_from_file, with_ablations
from leevla_jax.training import create_train_state
from leevla_jax.training.sharding import make_run_mesh, split_cpu


@dataclasses.dataclass(frozen=True)
class Variant:
    name: str
    model: str | None = None
    aux_batch: int = 0
    ablate: tuple[str, ...] = ()
    policy_ema: float = 0.0
    mesh: str = "single"


def parse_variant(text: str) -> Variant:
    """NAME[:k=v;k=v] -> Variant; raises ValueError naming the bad part."""
    name, _, rest = text.partition(":")
    if not name:
        raise ValueError(f"--variant {text!r}: needs a name before ':'")
    fields: dict = {}
    for part in filter(None, rest.split(";")):
        key, eq, value = part.partition("=")
        if not eq:
            raise ValueError(f"--variant {text!r}: {part!r} is not KEY=VALUE")
        if key == "model":
            fields["model"] = value
        elif key == "aux_batch":
            fields["aux_batch"] = int(value)
        elif key == "ablate":
            fields["ablate"] = tuple(filter(None, value.split(",")))
        elif key == "policy_ema":
            fields["policy_ema"] = float(value)
        elif key == "mesh":
            fields["mesh"] = value
        else:
            raise ValueError(
                f"--variant {text!r}: unknown key {key!r} (model, aux_batch, ablate, policy_ema, mesh)"
            )
    return Variant(name, **fields)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", default="mini")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--tokens", type=int, default=48)
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--steps", type=int, default=5, help="timed steps per variant and round")
    ap.add_argument("--variant", action="append", required=True, help="NAME[:k=v;...]")
    ap.add_argument("--json", default=None)
    ap.add_argument(
        "--cpu-devices", type=int, default=1, help="JAX CPU devices (train.py's --cpu-devices)"
    )
    a = ap.parse_args(argv)
    split_cpu(a.cpu_devices)  # before JAX's first operation
    try:
        variants = [parse_variant(v) for v in a.variant]
    except ValueError as e:
        sys.exit(f"step_variants: {e}")
    if len({v.name for v in variants}) != len(variants):
        sys.exit("step_variants: variant names must differ")

    runs = []
    for v in variants:
        mc = model_config_from_file(v.model) if v.model else get_scale(a.scale)
        tc = with_ablations(TRAIN_DEFAULTS.get(a.scale, TRAIN_DEFAULTS["mini"]), list(v.ablate))
        tc = dataclasses.replace(tc, aux_batch=v.aux_batch, policy_ema=v.policy_ema)
        batch = make_batch(mc, a.batch_size, a.tokens)
        state = create_train_state(mc, tc, jax.random.key(0))
        step, state, batch = placed_train_step(mc, tc, state, batch, make_run_mesh(v.mesh))
        t = time.perf_counter()
        state, m = step(state, batch, jax.random.key(0))
        jax.block_until_ready(m)
        runs.append(
            {
                "v": v,
                "step": step,
                "state": state,
                "batch": batch,
                "times": [],
                "compile_s": time.perf_counter() - t,
            }
        )

    key = 1
    for r in range(a.rounds):
        for i in range(len(runs)):
            run = runs[(i + r) % len(runs)]
            for _ in range(a.steps):
                t = time.perf_counter()
                run["state"], m = run["step"](run["state"], run["batch"], jax.random.key(key))
                jax.block_until_ready(m)
                run["times"].append(time.perf_counter() - t)
                key += 1

    for run in runs:
        run["median_s"] = float(np.median(run["times"]))
    base = runs[0]["median_s"]
    out = {
        "batch_size": a.batch_size,
        "rounds": a.rounds,
        "steps_per_round": a.steps,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "devices": len(jax.devices()),
        "load_avg_1m": os.getloadavg()[0],
        "variants": {
            run["v"].name: {
                **dataclasses.asdict(run["v"]),
                "step_ms": round(1000 * run["median_s"], 1),
                "step_ms_round_medians": [
                    round(1000 * float(np.median(run["times"][j : j + a.steps])), 1)
                    for j in range(0, len(run["times"]), a.steps)
                ],
                "samples_per_s": round(a.batch_size / run["median_s"], 1),
                "compile_s": round(run["compile_s"], 1),
                "ratio_to_first": round(run["median_s"] / base, 3),
            }
            for run in runs
        },
    }
    print(json.dumps(out, indent=1))
    if a.json:
        fileio.write_json(a.json, out)


if __name__ == "__main__":
    main()
