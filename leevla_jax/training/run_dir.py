"""The output folder of a training run (SPEC §6):

    OUT/config.json        config.RunConfig (run_config_to_json): {"scale", "model", "train",
                           "data", "eval", "mesh", ["pretrained"], ["resumes"]} (docs/TRAINING.md)
    OUT/norm_stats.json    action / proprio normalization statistics (leevla_jax.data.NormStats)
    OUT/metrics.jsonl      one JSON object per logged step
    OUT/tensorboard/       TensorBoard event files (tensorboardX)
    OUT/checkpoints/       orbax checkpoints (training.checkpoint.Checkpointer)
    OUT/eval/              the final evaluation (results.json, results.md, videos/)

JSON everywhere, no pickle. An existing run folder is refused unless resuming.
"""

from __future__ import annotations

import json
import math
import os

from leevla_jax import fileio
from leevla_jax.config import (
    ModelConfig,
    TrainConfig,
    model_config_from_dict,
    train_config_from_dict,
)

CONFIG = "config.json"
NORM_STATS = "norm_stats.json"
TOKENIZER = "tokenizer.json"  # a pretrained backbone's tokenizer (absent: byte-level)
METRICS = "metrics.jsonl"
CHECKPOINTS = "checkpoints"


class RunDirError(ValueError):
    pass


def prepare(out: str, *, resume: bool) -> None:
    """Create OUT, or check it is resumable. An existing non-empty OUT without resume is refused."""
    exists = os.path.isdir(out) and bool(os.listdir(out))
    if exists and not resume:
        raise RunDirError(
            f"{out} already exists and is not empty: pass --resume to continue "
            "that run, or choose another --out"
        )
    if resume and not os.path.isfile(os.path.join(out, CONFIG)):
        raise RunDirError(f"--resume: {out} has no {CONFIG}; nothing to resume")
    try:  # a read-only or full output fails here, before anything is collected or compiled
        os.makedirs(out, exist_ok=True)
        fileio.write_text(os.path.join(out, ".write-test"), "")
        os.remove(os.path.join(out, ".write-test"))
    except OSError as e:
        raise RunDirError(f"--out {out}: not writable ({e.strerror or e})") from e


def save_json_config(out: str, raw: dict) -> None:
    """config.json from its JSON dict (config.run_config_to_json, plus "resumes")."""
    fileio.write_json(os.path.join(out, CONFIG), raw)


def load_raw_config(out: str) -> dict:
    """OUT/config.json as a dict. Raises RunDirError naming the file."""
    path = os.path.join(out, CONFIG)
    if not os.path.isfile(path):
        raise RunDirError(f"{out} is not a run folder: {CONFIG} is missing")
    try:
        with open(path) as f:
            return json.load(f)
    except json.JSONDecodeError as e:
        raise RunDirError(f"{path}: not JSON ({e})") from e


def load_config(out: str) -> tuple[dict, ModelConfig, TrainConfig]:
    path = os.path.join(out, CONFIG)
    if not os.path.isfile(path):
        raise RunDirError(f"{out} is not a run folder: {CONFIG} is missing")
    try:
        with open(path) as f:
            raw = json.load(f)
        return raw, model_config_from_dict(raw["model"]), train_config_from_dict(raw["train"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise RunDirError(f"{path} does not match this code's config: {e}") from e


def truncate_metrics(out: str, step: int) -> int:
    """Drop the rows of OUT/metrics.jsonl with step >= `step` (logged by a killed run after its
    last checkpoint; the resumed run logs those steps again). Atomic (fileio): a crash leaves the
    old file or the new one. A torn last line (killed mid-write) is dropped too. -> rows kept."""
    path = os.path.join(out, METRICS)
    if not os.path.isfile(path):
        return 0
    keep = []
    with open(path) as f:
        for line in f:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and isinstance(row.get("step"), int) and row["step"] < step:
                keep.append(line if line.endswith("\n") else line + "\n")
    with open(path) as f:
        unchanged = f.read() == "".join(keep)
    if not unchanged:
        fileio.write_text(path, "".join(keep))
    return len(keep)


class MetricsLog:
    """metrics.jsonl (append) + TensorBoard scalars.

    resume_step: the step a resumed run continues from (its restored checkpoint): rows of later
    steps are dropped from metrics.jsonl first, and TensorBoard is told to purge its events of
    steps >= resume_step (tensorboardX `purge_step`), so every step appears exactly once.
    A row that cannot be written (full disk) is cut off again: no torn last line."""

    def __init__(self, out: str, tensorboard: bool = True, resume_step: int | None = None):
        if resume_step is not None:
            truncate_metrics(out, resume_step)
        self.path = os.path.join(out, METRICS)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(os.path.join(out, "tensorboard"), purge_step=resume_step)

    def _write(self, data: bytes) -> None:
        while data:  # os.write may write part of it
            data = data[os.write(self._fd, data) :]

    def log(self, step: int, metrics: dict) -> None:
        clean = {k: (v if math.isfinite(v) else str(v)) for k, v in metrics.items()}
        size = os.fstat(self._fd).st_size
        try:
            self._write((json.dumps({"step": step, **clean}) + "\n").encode())
        except OSError as e:
            os.ftruncate(self._fd, size)  # drop what part of the row was written
            raise OSError(
                e.errno, f"row of step {step} not written ({e.strerror or e})", self.path
            ) from e
        if self._tb is not None:
            for k, v in metrics.items():
                self._tb.add_scalar(f"train/{k}", v, step)

    def close(self) -> None:
        os.close(self._fd)
        if self._tb is not None:
            self._tb.close()
