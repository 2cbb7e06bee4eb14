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
`cache_bytes`, they are read once into memory ("memory" mode) and every epoch is a full
permutation of all frames. Otherwise ("stream" mode) each epoch permutes the demos, groups them
into windows of at most `cache_bytes // 2` image bytes (two windows live at once: the one being
served and the one a background thread reads ahead), and serves a permutation of the frames of
each window in turn — a shuffle buffer at demo granularity, the same trade-off as tf.data's. In
both modes the order is a pure function of (seed, epoch), every frame is served exactly once per
epoch (the last partial batch is dropped when drop_last), and `prefetch` batches are assembled
ahead of the consumer by one background thread, so thread timing never changes the result.
"""

from __future__ import annotations

import dataclasses
import os
import queue
import threading
from collections.abc import Iterator, Sequence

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
    """batch_size B, chunk T, image_size (int square / (h, w) / None = as stored), flip ("auto":
    rotate 180° when the file says macros_image_convention == "opengl", i.e. real LIBERO, or has
    no such attribute and 7-D (Panda) joint states; our files always say "opencv"),
    max_tokens M (None = the longest instruction's byte length), cache_bytes (image budget, see
    module docstring), prefetch (batches assembled ahead; 0 = synchronous)."""

    batch_size: int = 32
    chunk: int = 8
    image_size: int | tuple[int, int] | None = 64
    flip: bool | str = "auto"
    max_tokens: int | None = None
    cache_bytes: int = 2 << 30
    drop_last: bool = True
    prefetch: int = 2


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
        if config.batch_size < 1 or config.chunk < 1:
            raise ValueError(f"batch_size and chunk must be >= 1, got {config}")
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
        if config.cache_bytes < 0 or config.prefetch < 0:
            raise ValueError(f"cache_bytes and prefetch must be >= 0, got {config}")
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

    def _assemble(
        self, frames: np.ndarray, images: dict[str, np.ndarray], local: np.ndarray
    ) -> dict:
        """frames: i[N] global frame ids; images + local: the image store and each DEMO's first
        row in it (local[d] = row of frame 0 of demo d, -1 if absent)."""
        low, d, t, fut = self._lowdim(frames)
        row = local[d]
        if np.any(row < 0):
            raise RuntimeError("internal: frame outside the loaded image window")
        batch = {}
        for k in IMAGE_KEYS:
            batch[k] = images[k][row + t]
            batch["future_" + k] = images[k][row + fut]
        batch.update(low)
        return {k: batch[k] for k in BATCH_KEYS}

    def get_batch(self, frames: Sequence[int] | np.ndarray) -> dict[str, np.ndarray]:
        """The batch dict (module docstring) of the given global frame indices (any mode)."""
        frames = np.asarray(frames, np.int64)
        if frames.ndim != 1 or np.any(frames < 0) or np.any(frames >= self.num_frames):
            raise ValueError(f"frame indices must be a 1-D array in [0, {self.num_frames})")
        if self._images is not None:
            return self._assemble(frames, self._images, self.demo_start)
        # Stream mode: read only the frames needed (t and the clamped t+T) of each demo.
        low, d, t, fut = self._lowdim(frames)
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

    # ---------------------------------------------------------------------------------------
    def epoch_windows(
        self, seed: int, epoch: int, *, shuffle: bool = True
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """The epoch's serving plan: a list of (demos i[K], frames i[N]); pure function of (seed, epoch).

        memory mode: one window of all demos, frames a permutation of all frames.
        stream mode: demos permuted and cut into windows of <= cache_bytes // 2 image bytes.
        """
        rng = np.random.default_rng([int(seed), int(epoch)])
        if self.mode == "memory":
            frames = rng.permutation(self.num_frames) if shuffle else np.arange(self.num_frames)
            return [(np.arange(len(self.demo_len)), frames)]
        order = rng.permutation(len(self.demo_len)) if shuffle else np.arange(len(self.demo_len))
        budget = max(self.config.cache_bytes // 2, 1)
        windows, cur, cur_bytes = [], [], 0
        for d in order:
            b = int(self.demo_len[d]) * self.frame_bytes
            if cur and cur_bytes + b > budget:
                windows.append(np.asarray(cur))
                cur, cur_bytes = [], 0
            cur.append(d)
            cur_bytes += b
        if cur:
            windows.append(np.asarray(cur))
        out = []
        for w in windows:
            frames = np.concatenate([self.demo_start[d] + np.arange(self.demo_len[d]) for d in w])
            out.append((w, rng.permutation(frames) if shuffle else frames))
        return out

    def _batches_sync(
        self, seed: int, epochs: int | None, shuffle: bool, stop: threading.Event
    ) -> Iterator[dict]:
        B = self.config.batch_size
        epoch = 0
        while epochs is None or epoch < epochs:
            plan = self.epoch_windows(seed, epoch, shuffle=shuffle)
            pending: list[dict] = []
            npending = 0
            loader = _WindowReader(self, plan, stop) if self.mode == "stream" else None
            try:
                for wi, (demos, frames) in enumerate(plan):
                    if loader is None:
                        images, local = self._images, self.demo_start
                    else:
                        images, local = loader.get(wi)
                    pos = 0
                    while pos < len(frames):
                        take = min(B - npending, len(frames) - pos)
                        pending.append(self._assemble(frames[pos : pos + take], images, local))
                        npending += take
                        pos += take
                        if npending == B:
                            yield _concat(pending)
                            pending, npending = [], 0
                        if stop.is_set():
                            return
                if npending and not self.config.drop_last:
                    yield _concat(pending)
            finally:
                if loader is not None:
                    loader.close()
            epoch += 1

    def batches(
        self, seed: int, *, epochs: int | None = None, shuffle: bool = True
    ) -> Iterator[dict]:
        """Seeded batch iterator (module docstring): `epochs` passes (None = forever).

        With config.prefetch > 0 one background thread assembles batches ahead; the sequence of
        batches is identical either way. Close the iterator (or let it finish) to stop the thread.
        """
        stop = threading.Event()
        gen = self._batches_sync(seed, epochs, shuffle, stop)
        if self.config.prefetch <= 0:
            return gen
        return _prefetch(gen, self.config.prefetch, stop)

    def steps_per_epoch(self) -> int:
        B = self.config.batch_size
        return self.num_frames // B if self.config.drop_last else -(-self.num_frames // B)


def _concat(parts: list[dict]) -> dict:
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


class _WindowReader:
    """Reads the stream-mode windows of one epoch in a background thread, one window ahead."""

    def __init__(self, ds: LiberoDataset, plan, stop: threading.Event):
        self._q: queue.Queue = queue.Queue(maxsize=1)
        self._stop = stop
        self._closed = threading.Event()
        self._plan = plan
        self._ds = ds
        self._thread = threading.Thread(target=self._run, daemon=True, name="leevla-window-reader")
        self._thread.start()

    def _run(self):
        try:
            for wi, (demos, _) in enumerate(self._plan):
                images = self._ds._load_images(demos)
                local = np.full(len(self._ds.demo_len), -1, np.int64)
                local[demos] = np.concatenate([[0], np.cumsum(self._ds.demo_len[demos])[:-1]])
                while not (self._closed.is_set() or self._stop.is_set()):
                    try:
                        self._q.put((wi, images, local, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._closed.is_set() or self._stop.is_set():
                    return
        except BaseException as e:  # surfaced to the consumer, never swallowed
            self._q.put((-1, None, None, e))

    def get(self, wi: int):
        item = self._q.get()
        if item[3] is not None:
            raise item[3]
        assert item[0] == wi, (item[0], wi)
        return item[1], item[2]

    def close(self):
        self._closed.set()
        try:
            while True:
                self._q.get_nowait()
        except queue.Empty:
            pass
        self._thread.join(timeout=5)


_END = object()


def _prefetch(gen: Iterator[dict], size: int, stop: threading.Event) -> Iterator[dict]:
    """Runs `gen` in one background thread, `size` items ahead; re-raises its exceptions."""
    q: queue.Queue = queue.Queue(maxsize=size)

    def run():
        try:
            for item in gen:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
            q.put(_END)
        except BaseException as e:
            q.put(e)
        finally:
            gen.close()

    thread = threading.Thread(target=run, daemon=True, name="leevla-batch-prefetch")
    thread.start()

    def consume():
        try:
            while True:
                item = q.get()
                if item is _END:
                    return
                if isinstance(item, BaseException):
                    raise item
                yield item
        finally:
            stop.set()
            try:
                while True:
                    q.get_nowait()
            except queue.Empty:
                pass
            thread.join(timeout=5)

    return consume()
