"""Training samples and a seeded, shuffling batch iterator over LIBERO-layout files (SPEC §5).

A sample is one frame t of one demo. Its batch entries (shared interface (C)):

    agentview_rgb, eye_in_hand_rgb                 u8[B,H,W,3]   frame t
    future_agentview_rgb, future_eye_in_hand_rgb   u8[B,H,W,3]   frame min(t+T, L−1)
    proprio                                        f32[B,8]      normalized (ee_pos, ee_ori, gripper_states)
    actions                                        f32[B,T,7]    normalized a[t:t+T], last action repeated
    action_mask                                    bool[B,T]     False on the repeated tail
    tokens, token_mask                             i32[B,M], bool[B,M]   tokenizer.encode(instruction, M)

What is cached. Low-dimensional arrays (proprio, actions: 60 bytes a frame) of every demo are always
held in memory, normalized once. Images: if all frames of both views (after flip/resize) fit in
`cache_bytes`, they are read once into memory ("memory" mode); otherwise ("stream" mode)
`get_batch` reads from the files only the rows a batch needs (frames t and t+T of each demo).
Which frames make a batch is the caller's choice: train.py draws them per step from a seeded
generator (`make_batches`), so a resumed run sees the same batches; the samples themselves do
not depend on the mode (a test).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from leevla_jax.data import tokenizer
from leevla_jax.data.chunking import chunk_indices
from leevla_jax.data.libero_hdf5 import (
    IMAGE_KEYS,
    TaskFileInfo,
    inspect_task_file,
    list_task_files,
    read_image_rows,
    read_images,
    read_lowdim,
)
from leevla_jax.data.normalize import NormStats, compute_stats, normalize_actions, normalize_proprio

BATCH_KEYS = (
    "agentview_rgb",
    "eye_in_hand_rgb",
    "future_agentview_rgb",
    "future_eye_in_hand_rgb",
    "proprio",
    "actions",
    "action_mask",
    "tokens",
    "token_mask",
)


@dataclasses.dataclass(frozen=True)
class LoaderConfig:
    """chunk T, image_size (int square / (h, w) / None = as stored), flip ("auto":
    rotate 180° when the file says macros_image_convention == "opengl", i.e. real LIBERO, or has
    no such attribute and 7-D (Panda) joint states; our files always say "opencv"),
    max_tokens M (None = the longest instruction's byte length), cache_bytes (image budget, see
    module docstring)."""

    chunk: int = 8
    image_size: int | tuple[int, int] | None = 64
    flip: bool | str = "auto"
    max_tokens: int | None = None
    cache_bytes: int = 2 << 30


def _resolve_paths(paths) -> list[str]:
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    out: list[str] = []
    for p in paths:
        p = os.fspath(p)
        out.extend(list_task_files(p) if os.path.isdir(p) else [p])
    if not out:
        raise FileNotFoundError(f"no dataset files in {paths!r}")
    return out


class LiberoDataset:
    """All frames of the demos in `paths` (files or directories of `*.hdf5`), validated up front.

    stats: normalization statistics; None computes them from these demos (`self.stats`; save them
    with `self.stats.save(path)` next to the checkpoint).
    """

    def __init__(
        self,
        paths: str | os.PathLike | Sequence[str | os.PathLike],
        config: LoaderConfig = LoaderConfig(),
        stats: NormStats | None = None,
    ):
        if config.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {config}")
        if config.image_size is not None:
            hw = (
                (config.image_size,) * 2
                if isinstance(config.image_size, int)
                else tuple(config.image_size)
            )
            if len(hw) != 2 or not all(isinstance(v, int) and v > 0 for v in hw):
                raise ValueError(
                    f"image_size must be a positive int, (h, w) or None, got {config.image_size!r}"
                )
        if config.cache_bytes < 0:
            raise ValueError(f"cache_bytes must be >= 0, got {config}")
        if config.flip not in (True, False, "auto"):
            raise ValueError(f"flip must be True, False or 'auto', got {config.flip!r}")
        self.config = config
        self.files: list[TaskFileInfo] = [inspect_task_file(p) for p in _resolve_paths(paths)]
        hws = {d.image_hw for f in self.files for d in f.demos}
        if config.image_size is None and len(hws) > 1:
            raise ValueError(f"demos have different image sizes {sorted(hws)}: set image_size")
        if config.image_size is None:
            self.image_hw = next(iter(hws))
        elif isinstance(config.image_size, int):
            self.image_hw = (config.image_size, config.image_size)
        else:
            self.image_hw = tuple(config.image_size)
        # One entry per demo: (file index, demo name, start frame, length).
        self.demo_file, self.demo_name, lengths = [], [], []
        for fi, f in enumerate(self.files):
            for d in f.demos:
                self.demo_file.append(fi)
                self.demo_name.append(d.name)
                lengths.append(d.length)
        self.demo_len = np.asarray(lengths, np.int64)
        self._demo_file_arr = np.asarray(self.demo_file, np.int64)
        self.demo_start = np.concatenate([[0], np.cumsum(self.demo_len)[:-1]]).astype(np.int64)
        self.num_frames = int(self.demo_len.sum())
        self.frame_demo = np.repeat(np.arange(len(lengths)), self.demo_len)
        self.frame_t = np.arange(self.num_frames) - self.demo_start[self.frame_demo]

        low = [
            read_lowdim(self.files[fi].path, name)
            for fi, name in zip(self.demo_file, self.demo_name)
        ]
        self.raw_proprio = np.concatenate([x["proprio"] for x in low])  # f64[F, 8]
        self.raw_actions = np.concatenate([x["actions"] for x in low])  # f64[F, 7]
        self.stats = (
            stats if stats is not None else compute_stats(self.raw_actions, self.raw_proprio)
        )
        self.proprio = normalize_proprio(self.raw_proprio, self.stats)  # f32[F, 8]
        self.actions = normalize_actions(self.raw_actions, self.stats)  # f32[F, 7]

        instr = [f.language_instruction for f in self.files]
        self.max_tokens = config.max_tokens or max(len(s.encode("utf-8")) for s in instr)
        enc = [tokenizer.encode(s, self.max_tokens) for s in instr]
        self.task_tokens = np.stack([e[0] for e in enc])  # i32[num_files, M]
        self.task_token_mask = np.stack([e[1] for e in enc])  # bool[num_files, M]
        self.instructions = instr

        h, w = self.image_hw
        self.frame_bytes = 2 * h * w * 3
        self.mode = (
            "memory" if self.num_frames * self.frame_bytes <= config.cache_bytes else "stream"
        )
        self._images: dict[str, np.ndarray] | None = None
        if self.mode == "memory":
            self._images = self._load_images(np.arange(len(lengths)))

    # ---------------------------------------------------------------------------------------
    def _flip(self, fi: int) -> bool:
        if self.config.flip == "auto":
            f = self.files[fi]
            if (
                f.image_convention is None
            ):  # LIBERO releases without the attribute: Panda = 7 joints
                return all(d.joint_dim == 7 for d in f.demos)
            return f.image_convention.lower() == "opengl"
        return bool(self.config.flip)

    def _load_images(self, demos: np.ndarray) -> dict[str, np.ndarray]:
        """Images of `demos`, concatenated in that order: {key: u8[sum L, h, w, 3]}."""
        total = int(self.demo_len[demos].sum())
        h, w = self.image_hw
        out = {k: np.empty((total, h, w, 3), np.uint8) for k in IMAGE_KEYS}
        pos = 0
        for d in demos:
            fi = self.demo_file[d]
            imgs = read_images(
                self.files[fi].path,
                self.demo_name[d],
                flip=self._flip(fi),
                image_size=self.image_hw,
            )
            n = int(self.demo_len[d])
            for k in IMAGE_KEYS:
                out[k][pos : pos + n] = imgs[k]
            pos += n
        return out

    def demo_of(self, index: int) -> tuple[str, str, int]:
        """Global frame index -> (file path, demo name, t)."""
        d = int(self.frame_demo[index])
        return self.files[self.demo_file[d]].path, self.demo_name[d], int(self.frame_t[index])

    def _lowdim(self, frames: np.ndarray) -> tuple[dict, np.ndarray, np.ndarray, np.ndarray]:
        """Non-image entries of the batch of global frames `frames` i[N], plus each sample's
        (demo d, t, future index) for the image gather."""
        d = self.frame_demo[frames]
        t = self.frame_t[frames]
        act_i, mask, fut = chunk_indices(t, self.demo_len[d], self.config.chunk)
        fi = self._demo_file_arr[d]
        batch = {
            "proprio": self.proprio[frames],
            "actions": self.actions[self.demo_start[d][:, None] + act_i],
            "action_mask": mask,
            "tokens": self.task_tokens[fi],
            "token_mask": self.task_token_mask[fi],
        }
        return batch, d, t, fut

    def get_batch(self, frames: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        """The batch dict (module docstring) of the given global frame indices (any mode)."""
        frames = np.asarray(frames, np.int64)
        if frames.ndim != 1 or np.any(frames < 0) or np.any(frames >= self.num_frames):
            raise ValueError(f"frame indices must be a 1-D array in [0, {self.num_frames})")
        low, d, t, fut = self._lowdim(frames)
        if self._images is not None:  # memory mode: rows of the image store
            row = self.demo_start[d]
            batch = {}
            for k in IMAGE_KEYS:
                batch[k] = self._images[k][row + t]
                batch["future_" + k] = self._images[k][row + fut]
            batch.update(low)
            return {k: batch[k] for k in BATCH_KEYS}
        # Stream mode: read only the frames needed (t and the clamped t+T) of each demo.
        n = len(frames)
        h, w = self.image_hw
        batch = {}
        for k in IMAGE_KEYS:
            batch[k] = np.empty((n, h, w, 3), np.uint8)
            batch["future_" + k] = np.empty((n, h, w, 3), np.uint8)
        for dd in np.unique(d):
            sel = np.flatnonzero(d == dd)
            rows, inv = np.unique(np.concatenate([t[sel], fut[sel]]), return_inverse=True)
            fi = self.demo_file[dd]
            imgs = read_image_rows(
                self.files[fi].path,
                self.demo_name[dd],
                rows,
                flip=self._flip(fi),
                image_size=self.image_hw,
            )
            for k in IMAGE_KEYS:
                batch[k][sel] = imgs[k][inv[: len(sel)]]
                batch["future_" + k][sel] = imgs[k][inv[len(sel) :]]
        batch.update(low)
        return {k: batch[k] for k in BATCH_KEYS}
