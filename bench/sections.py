"""The sections of `python -m bench` (bench/run_all.py): each runs its bench script's own
function with a plan's sizes and returns a JSON-able dict; plus the machine facts of the report.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the repository


def versions() -> dict:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for dist in (
        "jax",
        "jaxlib",
        "flax",
        "optax",
        "mujoco",
        "mujoco-mjx",
        "numpy",
        "torch",
        "scikit-learn",
        "h5py",
    ):
        try:
            out[dist] = md.version(dist)
        except md.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def machine_facts() -> dict:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            names = [line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    mem = None
    try:
        with open("/proc/meminfo") as fh:
            mem = int(fh.readline().split()[1]) / 2**20  # GiB
    except (OSError, ValueError, IndexError):
        pass
    import jax

    return {
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "mem_gib": mem,
        "platform": platform.platform(),
        "jax_devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "versions": versions(),
    }


def run_losses(plan, args):
    from bench import losses as bl

    return {name: bl.bench_shape(name, bl.SHAPES[name], plan["repeats"]) for name in plan["shapes"]}


def run_physics(plan, args):
    from bench import envs as be

    # The full env.step (IK + task) compiles for minutes on the loaded machine: only at the
    # largest batch; the raw mjx.step at every batch gives the throughput-vs-batch curve.
    rows = [
        be.bench_physics(
            batch=b,
            control_steps=plan["control_steps"],
            repeats=plan["repeats"],
            env_step=(b == max(plan["batches"])),
        )
        for b in plan["batches"]
    ]
    rows = [
        {k: (None if isinstance(v, float) and v != v else v) for k, v in r.items()} for r in rows
    ]  # NaN (not measured) -> null in results.json
    return {"control_steps": plan["control_steps"], "repeats": plan["repeats"], "rows": rows}


def run_render(plan, args):
    from bench import render as br

    return br.main(
        [
            "--scenes",
            "goal",
            "--batch",
            str(plan["batch"]),
            "--size",
            str(plan["size"]),
            "--repeats",
            str(plan["repeats"]),
        ]
    )


def run_peer(plan, args):
    from bench import robosuite_peer as rp

    python = args.robosuite_python or rp.DEFAULT_PEER_PYTHON
    return rp.measure(python, plan["steps"], plan["repeats"], plan["batches"])


def run_collect(plan, args):
    from bench import data as bd

    ns = argparse.Namespace(
        suite="goal",
        tasks_n=plan["tasks_n"],
        episodes=plan["episodes"],
        image_size=64,
        batch=None,
        target_demos=50,
    )
    return bd.bench_collect(ns)


def run_loader(plan, args):
    from bench import data as bd
    from leevla_jax.config import TRAIN_DEFAULTS

    ns = argparse.Namespace(
        tasks=plan["tasks"],
        demos=plan["demos"],
        frames=plan["frames"],
        size=64,
        batch=TRAIN_DEFAULTS["mini"].batch_size,
        steps=plan["steps"],
        repeats=plan["repeats"],
        stream_cache_mb=plan["stream_cache_mb"],
    )
    return bd.bench_loader(ns)


def run_train(plan, args):
    """bench/torch_train_step.py in its own process, set up as train.py trains: without the MJX
    flag this process carries, on the scale's CPU devices (its run preset's mesh)."""
    import subprocess
    import tempfile

    from envs.xla import without_mjx_flag
    from leevla_jax.config import run_preset

    cpu_devices = run_preset(plan["scale"]).mesh.cpu_devices
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "train.json")
        cmd = [
            *(sys.executable, "-m", "bench.torch_train_step"),
            *("--scale", plan["scale"], "--batch-size", str(plan["batch_size"])),
            *("--tokens", str(plan["tokens"]), "--repeats", str(plan["repeats"])),
            *("--cpu-devices", str(cpu_devices), "--json", out),
        ]
        proc = subprocess.run(
            cmd, cwd=ROOT, env=without_mjx_flag(os.environ), capture_output=True, text=True
        )
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd[1:])} failed: {proc.stderr[-2000:]}")
        with open(out) as fh:
            return json.load(fh)


def run_eval(plan, args):
    from bench import eval as bev

    return bev.bench_eval(
        args.checkpoint,
        batch=plan["batch"],
        repeats=plan["repeats"],
        py_episodes=plan["py_episodes"],
        py_steps=plan["py_steps"],
        full_suite=plan["full_suite"] or args.full_suite,
    )


def find_metrics(path: str | None) -> str | None:
    """`path`, or the newest metrics.jsonl of a `mini` run under /tmp/mini*/ or runs/."""
    if path:
        if not os.path.isfile(path):
            raise FileNotFoundError(f"--metrics {path}: no such file")
        return path
    found = []
    for pattern in (
        "/tmp/mini*/run/metrics.jsonl",
        "/tmp/mini*/metrics.jsonl",
        os.path.join(ROOT, "runs", "*", "metrics.jsonl"),
    ):
        for p in glob.glob(pattern):
            try:
                with open(os.path.join(os.path.dirname(p), "config.json")) as fh:
                    if json.load(fh).get("scale") == "mini":
                        found.append(p)
            except (OSError, ValueError):
                continue
    return max(found, key=os.path.getmtime) if found else None


def read_metrics(path: str) -> list[dict]:
    rows = []
    with open(path) as fh:
        for n, line in enumerate(fh, 1):
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except ValueError as e:
                raise ValueError(f"{path}:{n}: not a JSON line ({e})") from e
    return [r for r in rows if isinstance(r, dict) and "step" in r]


def run_curves(plan, args):
    path = find_metrics(args.metrics)
    if path is None:
        return {"skipped": "no metrics.jsonl of a mini run found (pass --metrics PATH)"}
    rows = read_metrics(path)
    keys = [k for k in ("loss", "action", "p2p", "mc") if any(k in r for r in rows)]
    last = {k: [r[k] for r in rows if k in r][-10:] for k in keys}
    return {
        "path": path,
        "points": len(rows),
        "steps": rows[-1]["step"] if rows else 0,
        "first": {k: next((r[k] for r in rows if k in r), None) for k in keys},
        "last10_mean": {k: sum(v) / len(v) for k, v in last.items() if v},
        "rows": rows,
    }


RUNNERS = {
    "losses": run_losses,
    "physics": run_physics,
    "render": run_render,
    "peer": run_peer,
    "collect": run_collect,
    "loader": run_loader,
    "train": run_train,
    "eval": run_eval,
    "curves": run_curves,
}
