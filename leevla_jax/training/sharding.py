"""Data parallelism over all JAX devices (SPEC §6): a 1-D mesh with axis "data", the batch split
along it, parameters / optimizer state / keys replicated. XLA inserts the gradient all-reduce.

FSDP for the paper scales (large-paper: ~8 B parameters, ~128 GB of f32 params + AdamW state,
more than any one accelerator holds): `make_fsdp_mesh`, `fsdp_spec` (the rule),
`fsdp_shardings`, `shard_state_fsdp`, `shard_batch_fsdp`, `shard_train_step_fsdp` (below).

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


MESHES = ("auto", "single", "data", "fsdp")


def split_cpu(n: int) -> bool:
    """Ask JAX for `n` CPU devices (`jax_num_cpu_devices`; n <= 1 leaves JAX's own count). It
    must precede JAX's first operation: False when JAX had started already with another count
    (the process keeps its devices), else True."""
    if n <= 1 or jax.config.jax_num_cpu_devices == n:
        return True
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        return jax.local_device_count("cpu") == n
    return True


def make_run_mesh(kind: str = "auto", fsdp: int | None = None, devices=None) -> Mesh | None:
    """The mesh of train.py's `--mesh`: "auto" = data parallel over all devices when there are
    several, else none; "single" = none (one device); "data" = 1-D data parallel; "fsdp" =
    (n / fsdp, fsdp) FSDP (fsdp defaults to all devices). Raises ValueError naming the flag."""
    devices = jax.devices() if devices is None else devices
    n = len(devices)
    if kind not in MESHES:
        raise ValueError(f"--mesh {kind!r}: must be one of {', '.join(MESHES)}")
    if fsdp is not None and kind != "fsdp":
        raise ValueError(f"--fsdp {fsdp}: only with --mesh fsdp")
    if kind == "fsdp":
        if fsdp is not None and (fsdp < 1 or n % fsdp):
            raise ValueError(f"--fsdp {fsdp}: must be >= 1 and divide the {n} devices")
        return make_fsdp_mesh(fsdp, devices)
    if kind == "data" or (kind == "auto" and n > 1):
        return make_mesh(devices)
    return None


def mesh_size(mesh: Mesh | None) -> int:
    return 1 if mesh is None else int(mesh.devices.size)


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (batch) axis split over "data", other axes whole."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def check_divisible(batch_size: int, mesh: Mesh):
    n = mesh.devices.size
    if batch_size % n:
        raise ValueError(
            f"batch_size {batch_size} is not divisible by the {n} devices of the "
            "mesh: pick a multiple"
        )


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
    return jax.jit(
        train_step,
        in_shardings=(rep, bat, rep),
        out_shardings=(rep, rep),
        compiler_options=compiler_options,
    )


# ---- FSDP (large-paper) -------------------------------------------------------------------------
#
# A 2-D mesh ("data", "fsdp"): the batch is split over both axes (every device sees its own
# samples), each large parameter (and its AdamW moments, and the EMA target) is split along ONE
# axis over "fsdp", small arrays are replicated. XLA's SPMD partitioner inserts the all-gathers
# of the weights before use and the reduce-scatters of their gradients (ZeRO-3 / FSDP).

FSDP_AXIS = "fsdp"
FSDP_MIN_SIZE = 2**18  # elements (1 MiB in f32): norms, biases, LayerScale stay replicated


def make_fsdp_mesh(fsdp: int | None = None, devices=None) -> Mesh:
    """Mesh of shape (data, fsdp) = (n / fsdp, fsdp); fsdp defaults to all devices."""
    devices = np.asarray(jax.devices() if devices is None else devices)
    n = devices.size
    fsdp = n if fsdp is None else fsdp
    if fsdp < 1 or n % fsdp:
        raise ValueError(f"fsdp={fsdp} must divide the number of devices ({n})")
    return Mesh(devices.reshape(n // fsdp, fsdp), (DATA_AXIS, FSDP_AXIS))


def fsdp_spec(shape, fsdp_size: int, min_size: int = FSDP_MIN_SIZE) -> P:
    """The rule: arrays with fewer than `min_size` elements are replicated; otherwise the
    largest axis divisible by `fsdp_size` (the first of equal ones) is split over "fsdp";
    replicated when no axis divides."""
    shape = tuple(shape)
    if int(np.prod(shape, dtype=np.int64)) < min_size or fsdp_size == 1:
        return P()
    candidates = [i for i, s in enumerate(shape) if s % fsdp_size == 0]
    if not candidates:
        return P()
    axis = max(candidates, key=lambda i: (shape[i], -i))
    return P(*[FSDP_AXIS if i == axis else None for i in range(len(shape))])


def fsdp_shardings(tree, mesh: Mesh, min_size: int = FSDP_MIN_SIZE):
    """NamedSharding per leaf of `tree` (arrays or ShapeDtypeStructs, e.g. a TrainState or its
    `jax.eval_shape`)."""
    size = mesh.shape[FSDP_AXIS]
    return jax.tree_util.tree_map(
        lambda x: NamedSharding(mesh, fsdp_spec(np.shape(x), size, min_size)), tree
    )


def fsdp_batch_sharding(mesh: Mesh) -> NamedSharding:
    """Batch axis split over ("data", "fsdp") together."""
    return NamedSharding(mesh, P((DATA_AXIS, FSDP_AXIS)))


def shard_batch_fsdp(batch: dict, mesh: Mesh) -> dict:
    sh = fsdp_batch_sharding(mesh)
    return {k: jax.make_array_from_process_local_data(sh, np.asarray(v)) for k, v in batch.items()}


def shard_state_fsdp(state, mesh: Mesh, min_size: int = FSDP_MIN_SIZE):
    """Place a train state (or any pytree) by the FSDP rule."""
    return jax.device_put(state, fsdp_shardings(state, mesh, min_size))


def shard_train_step_fsdp(
    train_step,
    mesh: Mesh,
    abstract_state,
    min_size: int = FSDP_MIN_SIZE,
    compiler_options: dict | None = None,
):
    """jit an UNjitted train_step(state, batch, key) with the state sharded by the FSDP rule
    (in and out: the step keeps parameters where they live), the batch split over both mesh
    axes, key and metrics replicated. abstract_state: e.g. training.abstract_train_state(...)."""
    st = fsdp_shardings(abstract_state, mesh, min_size)
    rep = replicated(mesh)
    return jax.jit(
        train_step,
        in_shardings=(st, fsdp_batch_sharding(mesh), rep),
        out_shardings=(st, rep),
        compiler_options=compiler_options,
    )
