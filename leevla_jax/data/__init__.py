"""Data: LIBERO-layout HDF5 reading, normalization statistics, chunking and batch iteration.

  libero_hdf5   the HDF5 layout (SPEC §5): atomic writer, validating reader, image flip/resize
  normalize     q01/q99 action/proprio normalization, JSON save/load, exact inverse
  chunking      action-chunk / future-frame index arithmetic (last action repeated, t+T clamped)
  loader        LiberoDataset: samples, batch dict (interface C, `BATCH_KEYS`), seeded shuffling iterator
  tokenizer     byte-level instruction tokenizer Ψ
  collection    collection driver: runs `envs.collect` rollouts for the tasks that need demos and
                writes their episodes; `collect` its CLI, `workers` its worker processes

Only the collection modules import `envs` (and are not imported here): data flows one way,
envs returns episodes, this package writes them.
"""

from leevla_jax.data.chunking import chunk_indices
from leevla_jax.data.libero_hdf5 import (
    DatasetError,
    DemoInfo,
    TaskFileInfo,
    inspect_task_file,
    iter_demos,
    list_task_files,
    process_images,
    read_demo,
    read_image_rows,
    read_images,
    read_lowdim,
    validate_demo,
    write_task_file,
)
from leevla_jax.data.loader import BATCH_KEYS, LiberoDataset, LoaderConfig
from leevla_jax.data.normalize import (
    NormStats,
    compute_stats,
    normalize_actions,
    normalize_proprio,
    unnormalize_actions,
    unnormalize_proprio,
)

__all__ = [
    "BATCH_KEYS",
    "DatasetError",
    "DemoInfo",
    "LiberoDataset",
    "LoaderConfig",
    "NormStats",
    "TaskFileInfo",
    "chunk_indices",
    "compute_stats",
    "inspect_task_file",
    "iter_demos",
    "list_task_files",
    "normalize_actions",
    "normalize_proprio",
    "process_images",
    "read_demo",
    "read_image_rows",
    "read_images",
    "read_lowdim",
    "unnormalize_actions",
    "unnormalize_proprio",
    "validate_demo",
    "write_task_file",
]
