"""Data parallelism over all JAX devices (SPEC §6): a 1-D mesh with axis "data", the batch split
along it, parameters / optimizer state / keys replicated. XLA inserts the gradient all-reduce.

Multi-host: call `jax.distributed.initialize(...)` first (train.py does); `jax.devices()` then
spans every process and `shard_batch` assembles the global batch from each process's local
slice with `jax.make_array_from_process_local_data`.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

DATA_AXIS = "data"


def make_mesh(devices=None) -> Mesh:
    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over "data", other axes whole."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def check_divisible(batch_size: int, mesh: Mesh):
    n = mesh.devices.size
    if batch_size % n:
        raise ValueError(f"batch_size {batch_size} is not divisible by the {n} devices of the "
                         "mesh: pick a multiple")


def shard_batch(batch: dict, mesh: Mesh) -> dict:
    """Host batch (this process's slice; the whole batch in a single process) -> global arrays
    sharded along "data"."""
    sh = batch_sharding(mesh)
    return {k: jax.make_array_from_process_local_data(sh, np.asarray(v)) for k, v in batch.items()}


def replicate(tree, mesh: Mesh):
    """Place a pytree (e.g. the train state) replicated on every device of the mesh."""
    return jax.device_put(tree, replicated(mesh))


def shard_train_step(train_step, mesh: Mesh, compiler_options: dict | None = None):
    """jit an UNjitted train_step(state, batch, key) (make_train_step(..., jit=False)) with
    state/key replicated, batch split along "data", outputs replicated."""
    rep, bat = replicated(mesh), batch_sharding(mesh)
    return jax.jit(train_step, in_shardings=(rep, bat, rep), out_shardings=(rep, rep),
                   compiler_options=compiler_options)
