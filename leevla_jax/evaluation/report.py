"""Results of an evaluation: `results.json` (schema of SPEC §7 / the evaluation issue) and
`results.md`, the paper's table layout (per-instruction columns I1…I10 and the average)."""

from __future__ import annotations

import os
import numpy as np

from leevla_jax import fileio
from leevla_jax.evaluation.evaluator import SuiteOutcome

# SPEC §10: LIBERO success (%) of the paper's models, for side-by-side tables.
PAPER_LIBERO = {
    "LEEVLA-mini": {"spatial": 98.6, "object": 99.0, "goal": 97.0, "long": 95.5},
    "LEEVLA-large": {"spatial": 98.8, "object": 99.0, "goal": 98.6, "long": 96.4},
    "OpenVLA-OFT": {"spatial": 97.6, "object": 98.4, "goal": 97.9, "long": 94.5},
    "pi0.5": {"spatial": 97.0, "object": 99.0, "goal": 98.0, "long": 96.0},
}


def suite_summary(outcome: SuiteOutcome) -> dict:
    """Per-task success (mean over seeds × episodes) and the suite mean ± std over seeds."""
    per_seed = outcome.success.mean(axis=(0, 2))  # [seeds]: mean over tasks and episodes
    return {
        "success": float(outcome.success.mean()),
        "std": float(per_seed.std()),
        "per_seed": [float(x) for x in per_seed],
        "episodes": int(outcome.success.size),
        "diverged": int(outcome.diverged.sum()),
        "seconds": round(outcome.seconds, 2),
        "tasks": {
            task: {
                "instruction": instr,
                "success": float(outcome.success[i].mean()),
                "per_seed": [float(x) for x in outcome.success[i].mean(axis=1)],
                "outcomes": outcome.success[i].astype(int).tolist(),
            }
            for i, (task, instr) in enumerate(zip(outcome.tasks, outcome.instructions))
        },
    }


def results_json(outcomes: list[SuiteOutcome], protocol: dict, extra: dict | None = None) -> dict:
    return {
        "suites": {o.suite: suite_summary(o) for o in outcomes},
        "protocol": protocol,
        **(extra or {}),
    }


def results_markdown(results: dict, title: str = "LEEVLA-JAX") -> str:
    lines = [f"# Evaluation: {title}", ""]
    protocol = results["protocol"]
    lines.append(
        f"{protocol.get('episodes')} episodes × {len(protocol.get('seeds', []))} seeds per "
        f"task; success in %, mean ± std over seeds."
    )
    for suite, s in results["suites"].items():
        tasks = list(s["tasks"].items())
        lines += ["", f"## {suite}", ""]
        header = "| method | " + " | ".join(f"I{i + 1}" for i in range(len(tasks))) + " | Avg |"
        lines += [header, "|" + "---|" * (len(tasks) + 2)]
        cells = " | ".join(f"{100 * t['success']:.1f}" for _, t in tasks)
        lines.append(
            f"| {title} (ours) | {cells} | {100 * s['success']:.1f} ± {100 * s['std']:.1f} |"
        )
        for method, nums in PAPER_LIBERO.items():
            if suite in nums:
                lines.append(
                    f"| {method} (paper, LIBERO) | "
                    + " | ".join("—" for _ in tasks)
                    + f" | {nums[suite]:.1f} |"
                )
        lines += ["", "| | instruction | success % |", "|---|---|---|"]
        lines += [
            f"| I{i + 1} | {t['instruction']} | {100 * t['success']:.1f} |"
            for i, (_, t) in enumerate(tasks)
        ]
    lines += [
        "",
        "The paper's rows are LIBERO numbers: our scenes and model scale differ, so they "
        "are context, not a like-for-like comparison.",
    ]
    return "\n".join(lines) + "\n"


def write_results(out_dir: str, results: dict, title: str = "LEEVLA-JAX") -> None:
    fileio.write_json(os.path.join(out_dir, "results.json"), results, sort_keys=False)
    fileio.write_text(os.path.join(out_dir, "results.md"), results_markdown(results, title))


def write_suite_videos(out_dir: str, suite: str, videos: dict, episodes) -> None:
    """videos {task: [u8[T, H, W, 3] clip of each filmed episode]}, the filmed episodes'
    indices `episodes` in the same order -> OUT_DIR/videos/SUITE/<task>_<episode>.mp4."""
    for task, clips in videos.items():
        for e, frames in zip(episodes, clips):
            write_video(os.path.join(out_dir, "videos", suite, f"{task}_{e}.mp4"), frames)


def write_video(path: str, frames: np.ndarray, fps: int = 20) -> None:
    """frames: u8[T, H, W, 3] RGB -> mp4 (opencv, mp4v), written atomically (fileio)."""
    import cv2

    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [T, H, W, 3] uint8, got {frames.shape}")
    h, w = frames.shape[1:3]
    with fileio.atomic_path(path, suffix=".mp4") as tmp:  # opencv picks the container by extension
        writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            raise RuntimeError(f"opencv could not open a video writer for {path}")
        for frame in frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
