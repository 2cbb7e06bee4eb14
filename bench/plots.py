"""The plots of docs/BENCHMARKS.md (matplotlib, optional: a missing install skips the plot)."""

from __future__ import annotations

import os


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
