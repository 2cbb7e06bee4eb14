"""Every benchmark of the project in one run -> docs/BENCHMARKS.md (issue 10, "Benchmarks").

    python -m bench [--quick] [--only losses,physics,...] [--checkpoint RUN_DIR]
                    [--metrics PATH/metrics.jsonl] [--doc docs/BENCHMARKS.md]
                    [--out-dir bench/results] [--merge]

`--merge` re-measures only the `--only` sections into the earlier run's results.json (the other
sections keep their figures; each section's line in the document says which run measured it).

Sections, in the order they run (each reuses the function of its own bench script):

  losses    bench/losses.py: P2P, MC, DPP, SDG forward / forward+backward; MC vs its two N×N×D
            matmuls (floor); our k-means vs scikit-learn. Shapes `mini` (+ `paper` in full mode).
  physics   bench/envs.py `bench_physics` at several batch sizes: raw `mjx.step` and the full
            `env.step` under vmap vs native `mujoco.rollout` (1 and 2 threads), same model,
            initial states and controls -> the throughput-vs-batch plot.
  render    bench/render.py on the goal scene: renderer frames/s vs native `mj_multiRay`.
  collect   bench/data.py `bench_collect`: a scaled-down real collection, extrapolated to the
            goal suite's 10 × 50 demos.
  loader    bench/data.py `bench_loader` at the train batch size, compared with the train step.
  train     bench/torch_train_step.py: JAX train step vs PyTorch eager (parity mirror), `mini`.
  eval      bench/eval.py: jitted vs Python-loop evaluator, and one full goal suite.
  curves    loss curves of a `mini` run's metrics.jsonl (plot only).

Every figure is a median (min–max) over repeats; every ratio compares two measurements of the
same run (the machine is shared, absolute times move with its load: the load average before and
after is recorded). A section that fails is reported as failed in the document, the others still
run. `--quick` = tiny shapes / few repeats (seconds to a few minutes per section): a smoke test of
the machinery, not figures to quote.
"""

from __future__ import annotations

import argparse
import datetime
import glob
import json
import os
import platform
import shlex
import sys
import time
import traceback

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
# One process measures physics and training, so it takes the physics processes' flag (SPEC §9,
# before JAX starts). train.py trains WITHOUT it: its train-step figures are
# bench/bench_train_step.py and bench/torch_train_step.py, which run without it by default.
from envs.xla import set_mjx_flag  # noqa: E402
from leevla_jax import fileio  # noqa: E402

set_mjx_flag()

SECTIONS = ("losses", "physics", "render", "collect", "loader", "train", "eval", "curves")
# Run order: the headline comparisons first, so that an interrupted run still has them (the
# document is rewritten after every section); the document keeps the SECTIONS order.
RUN_ORDER = ("curves", "train", "eval", "physics", "render", "loader", "losses", "collect")

# Sizes per mode. quick: smoke test; full: the recorded figures (~30 min on the shared 2-core
# machine at load average ~8; sized down so that it fits next to the other engineers' jobs).
PLANS = {
    "quick": {
        "losses": dict(shapes=("mini",), repeats=2),
        "physics": dict(batches=(8, 16), control_steps=2, repeats=2),
        "render": dict(batch=8, size=64, repeats=2),
        "collect": dict(tasks_n=1, episodes=2),
        "loader": dict(tasks=2, demos=2, frames=60, steps=10, repeats=1, stream_cache_mb=1),
        "train": dict(batch_size=2, repeats=2, scale="tiny", tokens=16),
        "eval": dict(batch=4, repeats=1, py_episodes=1, py_steps=20, full_suite=False),
    },
    "full": {
        "losses": dict(shapes=("mini", "paper"), repeats=5),
        "physics": dict(batches=(16, 64, 128), control_steps=5, repeats=2),
        "render": dict(batch=64, size=64, repeats=3),
        "collect": dict(tasks_n=0, episodes=2),  # all 10 tasks (their lengths differ 2x)
        "loader": dict(tasks=10, demos=10, frames=120, steps=50, repeats=3, stream_cache_mb=64),
        "train": dict(batch_size=16, repeats=3, scale="mini", tokens=48),
        "eval": dict(batch=128, repeats=1, py_episodes=2, py_steps=0, full_suite=False),
    },
}


# --------------------------------------------------------------------------------------------
# Machine facts
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# Sections: each returns a JSON-able dict
# --------------------------------------------------------------------------------------------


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
    from bench import torch_train_step as bt

    return bt.bench_torch_vs_jax(
        ("full", "action-only"),
        scale=plan["scale"],
        batch_size=plan["batch_size"],
        tokens=plan["tokens"],
        repeats=plan["repeats"],
    )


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
    "collect": run_collect,
    "loader": run_loader,
    "train": run_train,
    "eval": run_eval,
    "curves": run_curves,
}


# --------------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------------


def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        return plt
    except ImportError:
        return None


def plot_physics(res, path) -> str | None:
    plt = _plt()
    if plt is None:
        return None
    rows = res["rows"]
    b = [r["batch"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 4))
    for key, label in (
        ("mjx_raw_physics_steps_per_s", "MJX mjx.step (vmap)"),
        ("mjx_env_physics_steps_per_s", "MJX env.step (IK + task, vmap)"),
        ("native_1thread_physics_steps_per_s", "native mujoco.rollout, 1 thread"),
        ("native_2thread_physics_steps_per_s", "native mujoco.rollout, 2 threads"),
    ):
        pts = [(x, r[key]) for x, r in zip(b, rows) if r[key] is not None]
        ax.plot(*zip(*pts), "o-" if len(pts) > 1 else "s", label=label)
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch (environments)")
    ax.set_ylabel("physics steps / s")
    ax.set_title("Goal scene physics throughput (CPU)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_curves(res, path) -> str | None:
    plt = _plt()
    if plt is None or "rows" not in res:
        return None
    rows = res["rows"]
    fig, ax = plt.subplots(figsize=(6, 4))
    for k, label in (("loss", "total"), ("action", "L_action"), ("p2p", "L_P2P"), ("mc", "L_MC")):
        pts = [(r["step"], r[k]) for r in rows if k in r]
        if pts:
            ax.plot(*zip(*pts), label=label)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_title(f"mini run: {os.path.dirname(res['path'])}")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------------------------
# Markdown
# --------------------------------------------------------------------------------------------


def _ms(t):
    return f"{t['median_ms']:.1f} ({t['min_ms']:.1f}–{t['max_ms']:.1f})"


def _rate_range(values):
    import statistics

    return f"{statistics.median(values):,.0f} ({min(values):,.0f}–{max(values):,.0f})"


def md_losses(res):
    from bench import losses as bl

    return bl.markdown(res)


def md_physics(res):
    lines = [
        f"{res['control_steps']} control steps × 10 substeps per call, median over "
        f"{res['repeats']} calls (the range of one row is not kept by `bench_physics`).",
        "",
        "| batch | MJX mjx.step | MJX env.step | native 1 thread | native 2 threads | "
        "MJX env / native 2 thr | MJX raw / native 2 thr |",
        "|---|---|---|---|---|---|---|",
    ]
    num = lambda x, f: "—" if x is None else format(x, f)  # not measured at this batch
    for r in res["rows"]:
        lines.append(
            f"| {r['batch']} | {r['mjx_raw_physics_steps_per_s']:,.0f} | "
            f"{num(r['mjx_env_physics_steps_per_s'], ',.0f')} | "
            f"{r['native_1thread_physics_steps_per_s']:,.0f} | "
            f"{r['native_2thread_physics_steps_per_s']:,.0f} | "
            f"**{num(r['mjx_env_vs_native_2thread'], '.3f')}** | {r['mjx_raw_vs_native_2thread']:.3f} |"
        )
    lines.append(
        "\nPhysics steps/s (one physics step = one `mjx.step` of one environment; "
        "an env control step is 10 of them plus IK, the task predicate and the expert "
        "tracker; `env.step` is timed at the largest batch only, its compile takes "
        "minutes here). Native: `mujoco.rollout` of the same model from the same "
        "initial states with the same controls."
    )
    return "\n".join(lines)


def md_render(res):
    lines = [
        "| scene | camera | batch | renderer frames/s | native mj_multiRay frames/s (1 thread) | "
        "renderer / native | geom-id agreement (or tie) |",
        "|---|---|---|---|---|---|---|",
    ]
    for scene, r in res.items():
        for cam, c in r["cameras"].items():
            lines.append(
                f"| {scene} | {cam} | {r['batch']} | {c['render_fps']:,.0f} | "
                f"{c['native_multiray_fps_1thread']:,.0f} | **{c['render_over_native']:.2f}×** | "
                f"{c['id_agreement_or_tie']:.5f} |"
            )
        lines.append(
            f"| {scene} | both, one call | {r['batch']} | {r['both_cameras_fps']:,.0f} (each) | | | |"
        )
    lines.append("\nMedian over the repeats (bench/render.py keeps only the median).")
    return "\n".join(lines)


def collect_rate_estimate(res) -> float | None:
    """Seconds for the target collection from the measured rates: compile + the env steps it
    needs (target demos × measured frames per demo × attempts per demo, over the batch's slots)
    / the measured env steps/s + its frames / the measured render rate. bench_collect's own
    linear extrapolation scales the whole measured wall time, idle slots of a tiny run included,
    so it overestimates a run that fills its slots."""
    m, e = res["measured"], res["extrapolated"]
    if (
        not m["demos"]
        or not m["physics_env_steps_per_s"]
        or m["physics_env_steps_per_s"] != m["physics_env_steps_per_s"]
    ):
        return None
    demos = e["demos_per_task"] * e["tasks"]
    frames = demos * m["frames"] / m["demos"]
    t = (
        m["compile_and_first_calls_s"]
        + frames * m["attempts"] / m["demos"] / m["physics_env_steps_per_s"]
    )
    render = m["render_frames_per_s(2 views)"]
    if render and render == render:
        t += frames / render
    return t


def md_collect(res):
    m, e = res["measured"], res["extrapolated"]
    rate = collect_rate_estimate(res)
    return "\n".join(
        [
            f"Scaled-down real collection: {len(res['tasks'])} goal task(s) × {res['episodes_per_task']} "
            f"demos at {res['image_size']}×{res['image_size']} (one run, no repeats).",
            "",
            "| measured | value |",
            "|---|---|",
            f"| total wall | {res['measured_total_s']:.1f} s |",
            f"| compile + first calls | {m['compile_and_first_calls_s']:.1f} s |",
            f"| env steps/s in the rollout (batch {m['batch']}) | {m['physics_env_steps_per_s']:,.1f} |",
            f"| render frames/s (2 views) | {m['render_frames_per_s(2 views)']:,.1f} |",
            f"| expert success | {m['expert_success_rate']:.2f} ({m['demos']} demos, {m['attempts']} attempts) |",
            f"| extrapolated linearly (bench_collect: compile + rest × demos ratio): {e['tasks']} "
            f"tasks × {e['demos_per_task']} demos | {e['total_s'] / 60:.1f} min (target ≤ 10 min) |",
            f"| **estimated from the rates** (compile + frames × attempts/demo / env steps/s + "
            f"frames / render rate{'' if m['render_frames_per_s(2 views)'] == m['render_frames_per_s(2 views)'] else '; no render rate measured: rendering not included'}) "
            f"| **{rate / 60:.1f} min** |"
            if rate
            else "| rate-based estimate | n/a |",
        ]
    )


def md_loader(res, train):
    lines = [
        f"Synthetic dataset: {res['dataset']['tasks']} tasks × {res['dataset']['demos_per_task']} "
        f"demos, {res['dataset'].get('frames', '?')} frames at {res['dataset']['image']}×"
        f"{res['dataset']['image']}; batch {res['batch']}, chunk {res['chunk']}.",
        "",
        "| mode | batches/s, median (min–max) |",
        "|---|---|",
    ]
    for k, r in res["results"].items():
        lines.append(f"| {k} | {_rate_range(r['all'])} |")
    if train and "full" in train and train["full"]["batch_size"] == res["batch"]:
        step_ms = train["full"]["jax"]["median_ms"]
        best = res["results"].get("memory/prefetch=2", next(iter(res["results"].values())))
        lines.append(
            f"\nLoader (memory, prefetch 2) / JAX train step (full loss, batch "
            f"{res['batch']}, {step_ms:.0f} ms) = **{best['batches_per_s'] * step_ms / 1e3:,.0f}×** "
            "(batches delivered per train step; target ≫ 1)."
        )
    return "\n".join(lines)


def md_train(res):
    from bench import torch_train_step as bt

    text = bt.markdown(res)
    chk = "; ".join(
        f"{v}: JAX {r['first_step_loss']['jax']:.5f} / torch {r['first_step_loss']['torch']:.5f}"
        for v, r in res.items()
    )
    return text + f"\n\nFirst-step loss on the same parameters and batch (same model check): {chk}."


def md_eval(res):
    from bench import eval as bev

    return bev.markdown(res)


def md_curves(res, plot):
    if "skipped" in res:
        return f"Skipped: {res['skipped']}."
    first, last = res["first"], res["last10_mean"]
    lines = [
        f"`{res['path']}`: {res['points']} logged points up to step {res['steps']}.",
        "",
        "| loss | first logged | mean of the last 10 logged |",
        "|---|---|---|",
    ]
    for k in first:
        if first[k] is not None:
            lines.append(f"| {k} | {first[k]:.3f} | {last.get(k, float('nan')):.3f} |")
    if plot:
        lines.append(f"\n![loss curves]({plot})")
    return "\n".join(lines)


def markdown(report) -> str:
    m = report["machine"]
    v = m["versions"]
    la0, la1 = report["load_before"], report["load_after"]
    out = [
        "# Benchmarks (`python -m bench`)",
        "",
        "Written by `bench/run_all.py`; design notes at the end. Each figure is a median "
        "(min–max) over repeats unless a row says otherwise; each ratio compares two measurements "
        "of the same run. The machine is shared: absolute times move with the load average "
        "(recorded below), the same-run ratios much less.",
        "",
        f"- Command: `{report['command']}` ({report['mode']} mode)",
        f"- Date (UTC): {report['started']} → {report['finished']} ({report['wall_s'] / 60:.1f} min)",
        f"- Machine: {m['cpu']}, {m['cpu_count']} CPUs, {m['mem_gib']:.0f} GiB, {m['platform']}; "
        f"JAX devices {', '.join(m['jax_devices'])}",
        f"- Load average (1/5/15 min) before: {la0[0]:.2f} / {la0[1]:.2f} / {la0[2]:.2f}; after: "
        f"{la1[0]:.2f} / {la1[1]:.2f} / {la1[2]:.2f}",
        f"- XLA_FLAGS: `{m['xla_flags']}` (SPEC §9; collection and eval.py run with it, train.py trains without it: envs/xla.py)",
        "- Versions: " + ", ".join(f"{k} {val}" for k, val in v.items()),
    ]
    if report.get("merged_into"):
        out += [
            f"- Merged (`--merge`): this run re-measured {', '.join(report['remeasured'])} "
            f"into the run of {report['merged_into']}; each section's line says which run "
            "measured it. Headline ratios that combine two sections (loader / train step) "
            "are only same-run where both sections were."
        ]
    if report["mode"] == "quick":
        out += [
            "",
            "> **Quick mode**: tiny shapes and few repeats, a smoke test of the benchmark "
            "machinery. Do not quote these numbers.",
        ]
    res = report["results"]
    titles = {
        "losses": "Loss library (bench/losses.py)",
        "physics": "Physics: MJX vs native MuJoCo (bench/envs.py)",
        "render": "Renderer vs native ray casting (bench/render.py)",
        "collect": "Data collection (bench/data.py collect)",
        "loader": "Data loader vs train step (bench/data.py loader)",
        "train": "Train step: JAX vs PyTorch eager (bench/torch_train_step.py)",
        "eval": "Closed-loop evaluation: jitted vs Python loop (bench/eval.py)",
        "curves": "Loss curves of a mini run",
    }
    summary = headline(res)
    if summary:
        out += [
            "",
            "## Headline ratios (same run)",
            "",
            "| comparison | measured | target |",
            "|---|---|---|",
        ] + summary
    for sec in report["sections"]:
        wall = report["section_s"].get(sec)
        who = report.get("section_runs", {}).get(sec) if report.get("merged_into") else None
        when = (
            f" Measured {who['started']} UTC by `{who['command']}`, load before "
            f"{who['load_before'][0]:.2f}."
            if who
            else ""
        )
        out += ["", f"## {titles[sec]}", ""] + (
            [f"Section wall time: {wall:.0f} s.{when}", ""] if wall is not None else []
        )
        r = res.get(sec)
        if r is None:
            out.append("Not run (yet).")
            continue
        if "error" in r:
            out.append(f"**Failed**: `{r['error']}`")
            continue
        if sec == "physics":
            out.append(md_physics(r))
            if report["plots"].get("physics"):
                out.append(f"\n![physics throughput vs batch]({report['plots']['physics']})")
        elif sec == "loader":
            out.append(
                md_loader(
                    r, res.get("train") if "error" not in res.get("train", {"error": 1}) else None
                )
            )
        elif sec == "curves":
            out.append(md_curves(r, report["plots"].get("curves")))
        else:
            out.append(
                {
                    "losses": md_losses,
                    "render": md_render,
                    "collect": md_collect,
                    "train": md_train,
                    "eval": md_eval,
                }[sec](r)
            )
    out += ["", DESIGN]
    return "\n".join(out) + "\n"


def _ok(res, sec):
    r = res.get(sec)
    return isinstance(r, dict) and "error" not in r and "skipped" not in r


def headline(res) -> list[str]:
    rows = []
    if _ok(res, "losses"):
        for name, r in res["losses"].items():
            q = r["ratios"]
            rows.append(
                f"| MC fwd+bwd / its matmul floor (`{name}` shape) | "
                f"{q['mc_fwd_bwd_over_floor']:.2f}× | ≤ 1.5× |"
            )
            rows.append(
                f"| scikit-learn KMeans / our k-means (`{name}`) | "
                f"{q['sklearn_over_ours_kmeans']:.2f}× | > 1 |"
            )
    if _ok(res, "physics"):
        r = max(res["physics"]["rows"], key=lambda r: r["batch"])
        if r["mjx_env_vs_native_2thread"] is not None:
            rows.append(
                f"| MJX env.step / native rollout 2 threads (batch {r['batch']}) | "
                f"{r['mjx_env_vs_native_2thread']:.3f} | ≥ 0.25 |"
            )
    if _ok(res, "render"):
        for scene, r in res["render"].items():
            for cam, c in r["cameras"].items():
                rows.append(
                    f"| renderer / native mj_multiRay, {cam} (batch {r['batch']}) | "
                    f"{c['render_over_native']:.2f}× ({c['render_fps']:,.0f} frames/s) | ≥ 1,000 frames/s |"
                )
    if _ok(res, "collect"):
        rate = collect_rate_estimate(res["collect"])
        rows.append(
            f"| collection, goal 10 × 50 demos (estimated from a scaled-down run) | "
            f"{res['collect']['extrapolated']['total_s'] / 60:.1f} min linear, "
            f"{rate / 60 if rate else float('nan'):.1f} min from the rates | ≤ 10 min |"
        )
    if _ok(res, "loader") and _ok(res, "train") and "full" in res["train"]:
        lr = res["loader"]["results"].get("memory/prefetch=2")
        if lr and res["train"]["full"]["batch_size"] == res["loader"]["batch"]:
            rows.append(
                f"| loader batches per train step (batch {res['loader']['batch']}) | "
                f"{lr['batches_per_s'] * res['train']['full']['jax']['median_ms'] / 1e3:,.0f}× | ≫ 1 |"
            )
    if _ok(res, "train"):
        for v, r in res["train"].items():
            rows.append(
                f"| PyTorch eager / JAX train step, {v} (`{r['scale']}`, batch {r['batch_size']}, "
                f"torch's faster thread count: {r['torch_threads']}) | "
                f"{r['torch_over_jax']:.2f}× | none set (> 1: JAX faster) |"
            )
    if _ok(res, "eval"):
        r = res["eval"]
        rows.append(
            f"| jitted / Python-loop evaluator (episodes/min) | {r['jitted_over_python']:.1f}× | ≥ 5× |"
        )
        rows.append(
            f"| one full goal suite, 500 episodes | {r['full_suite_s'] / 60:.1f} min "
            f"({'measured' if 'full_suite_measured_s' in r else 'extrapolated'}) | ≤ 15 min |"
        )
    return rows


DESIGN = """## How the benchmarks are built (design notes)

- One entry point, `python -m bench` (`bench/__main__.py` → `bench/run_all.py`), calls the
  functions of the individual bench scripts in one process: `bench/losses.py:bench_shape`,
  `bench/envs.py:bench_physics`, `bench/render.py:main`, `bench/data.py:bench_collect` /
  `bench_loader`, `bench/torch_train_step.py:bench_torch_vs_jax`, `bench/eval.py:bench_eval`.
  Each script keeps its own CLI. The XLA flag of SPEC §9 is set before JAX starts, as in
  `train.py`/`eval.py`, so every JAX figure is measured the way the project runs it.
- Raw results (every repeat) are written to `bench/results/results.json` (or `--out-dir`);
  the plots next to it.
- Compile time is excluded from step medians and reported separately where it matters.
- Train step vs PyTorch: the PyTorch side is the parity mirror (`tests/torch_mirror`, imported
  by path), a functional eager implementation checked against this code's golden vectors, fed
  the JAX model's initial parameters and the same batch (the first-step losses are printed as
  a same-model check). Augmentation is off on both sides (the mirror has none). The mirror
  follows SPEC §2's one-sample loss functions with Python loops over the batch (k-means++
  seeding has inner loops over clusters and trials): the `full` ratio measures that eager
  reference as written, the `action-only` ratio (no per-sample code on either side) measures
  the model itself. torch is timed with 1 intra-op thread and with its default (2): on the
  loaded shared machine the 2-thread OpenMP team was 10-100x slower than one thread (its
  threads wait for each other whenever one is descheduled), so the headline takes torch's
  faster setting, to not flatter JAX.
- Evaluation: both evaluators run the whole horizon of every episode (success is latched, not a
  stopping condition), so the cost does not depend on the policy's weights: by default a `mini`
  policy with fresh parameters is timed (`--checkpoint RUN_DIR` for a trained one). The Python
  loop is slow and runs only a few episodes (optionally truncated with `--py-steps`, then
  extrapolated per episode-step); the full suite is extrapolated from the warm batch time
  (every batch has the same padded shape) unless `--full-suite` runs it.
- Not timed asserts: the tests (`tests/test_bench.py`) only check that the machinery produces a
  well-formed table."""


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------


def run(args) -> dict:
    mode = "quick" if args.quick else "full"
    plan = PLANS[mode]
    sections = [s.strip() for s in args.only.split(",")] if args.only else list(SECTIONS)
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise SystemExit(f"--only: unknown sections {unknown}; valid: {', '.join(SECTIONS)}")
    os.makedirs(args.out_dir, exist_ok=True)
    started = datetime.datetime.now(datetime.timezone.utc)
    report = {
        "mode": mode,
        "command": args.command,
        "sections": sections,
        "started": started.strftime("%Y-%m-%d %H:%M:%S"),
        "load_before": os.getloadavg(),
        "machine": machine_facts(),
        "results": {},
        "section_s": {},
        "plots": {},
    }
    if args.merge:
        report = merged_report(report, os.path.join(args.out_dir, "results.json"))
    else:
        report["sections"] = [s for s in SECTIONS if s in sections]
    for sec in sorted(sections, key=RUN_ORDER.index):
        print(f"[bench] {sec} ...", flush=True)
        report.setdefault("section_runs", {})[sec] = {
            "command": args.command,
            "started": report["started"],
            "load_before": list(os.getloadavg()),
        }
        t0 = time.perf_counter()
        try:
            report["results"][sec] = RUNNERS[sec](plan.get(sec, {}), args)
        except Exception as e:  # one failing benchmark must not hide the others
            traceback.print_exc()
            report["results"][sec] = {"error": f"{type(e).__name__}: {e}"}
        report["section_s"][sec] = time.perf_counter() - t0
        print(f"[bench] {sec}: {report['section_s'][sec]:.0f} s", flush=True)
        write_outputs(report, args, final=False)
    write_outputs(report, args, final=True)
    return report


def merged_report(new: dict, path: str) -> dict:
    """--merge: an earlier run's report (results.json) whose sections this run re-measures; the
    other sections keep their figures, and every section keeps who measured it and when
    (`section_runs`, shown in its heading line)."""
    if not os.path.isfile(path):
        raise SystemExit(f"--merge: no earlier results at {path}")
    with open(path) as fh:
        old = json.load(fh)
    if old.get("mode") != new["mode"]:
        raise SystemExit(f"--merge: {path} is a {old.get('mode')} run, this one is {new['mode']}")
    runs = old.get("section_runs") or {}
    for sec in old["sections"]:
        runs.setdefault(
            sec,
            {
                "command": old["command"],
                "started": old["started"],
                "load_before": old["load_before"],
            },
        )
    merged = dict(
        old,
        section_runs=runs,
        command=new["command"],
        machine=new["machine"],
        merged_into=old.get("merged_into", old["started"]),
        remeasured=new["sections"],
    )
    merged["sections"] = [s for s in SECTIONS if s in old["sections"] or s in new["sections"]]
    merged["started"], merged["load_before"] = new["started"], new["load_before"]
    return merged


def write_outputs(report, args, final: bool, stamp: bool = True):
    """Plots, docs/BENCHMARKS.md and results.json from what has run so far (stamp=False keeps
    the report's own end time and load average: re-rendering an earlier run)."""
    doc_dir = os.path.dirname(os.path.abspath(args.doc))
    rel = lambda p: os.path.relpath(p, doc_dir)
    if _ok(report["results"], "physics"):
        p = plot_physics(
            report["results"]["physics"], os.path.join(args.out_dir, "physics_throughput.png")
        )
        if p:
            report["plots"]["physics"] = rel(p)
    if _ok(report["results"], "curves"):
        p = plot_curves(
            report["results"]["curves"], os.path.join(args.out_dir, "mini_loss_curves.png")
        )
        if p:
            report["plots"]["curves"] = rel(p)
    if stamp:
        finished = datetime.datetime.now(datetime.timezone.utc)
        started = datetime.datetime.strptime(report["started"], "%Y-%m-%d %H:%M:%S").replace(
            tzinfo=datetime.timezone.utc
        )
        report["finished"] = finished.strftime("%Y-%m-%d %H:%M:%S") + (
            "" if final else " (running)"
        )
        report["wall_s"] = (finished - started).total_seconds()
        report["load_after"] = os.getloadavg()
    text = markdown(report)
    fileio.write_text(args.doc, text)
    raw = dict(report)
    if _ok(raw["results"], "curves"):  # the curve's rows are in the run's own metrics.jsonl
        raw["results"] = dict(
            raw["results"],
            curves={k: v for k, v in raw["results"]["curves"].items() if k != "rows"},
        )
    with open(os.path.join(args.out_dir, "results.json"), "w") as fh:
        json.dump(raw, fh, indent=1, default=str)
    if final:
        print(f"[bench] wrote {args.doc} and {os.path.join(args.out_dir, 'results.json')}")


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny shapes, few repeats (smoke test)")
    ap.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(SECTIONS)}")
    ap.add_argument(
        "--checkpoint",
        default=None,
        help="run folder for the eval benchmark "
        "(default: a fresh mini policy; the speed does not depend on the weights)",
    )
    ap.add_argument("--full-suite", action="store_true", help="eval: run the whole goal suite")
    ap.add_argument("--metrics", default=None, help="metrics.jsonl of a mini run (loss curves)")
    ap.add_argument("--doc", default=os.path.join(ROOT, "docs", "BENCHMARKS.md"))
    ap.add_argument("--out-dir", default=os.path.join(ROOT, "bench", "results"))
    ap.add_argument(
        "--merge",
        action="store_true",
        help="re-measure --only's sections into the existing --out-dir/results.json",
    )
    ap.add_argument(
        "--from-json",
        default=None,
        metavar="RESULTS_JSON",
        help="only rewrite --doc from the raw results of an earlier run",
    )
    args = ap.parse_args(argv)
    if args.from_json:
        return rerender(args.from_json, args)
    args.command = "python -m bench " + " ".join(shlex.quote(a) for a in argv)
    return run(args)


def rerender(path: str, args) -> dict:
    """Rewrite the document (and plots) from an earlier run's results.json (same figures; the
    loss-curve rows are not stored there, the existing curve plot is kept)."""
    with open(path) as fh:
        report = json.load(fh)
    args.out_dir = os.path.dirname(os.path.abspath(path))
    write_outputs(report, args, final=True, stamp=False)
    return report


if __name__ == "__main__":
    main()
