"""Orbax checkpoints of the train state (SPEC §6; no pickle).

Layout: <dir>/<step>/{state, meta}: `state` is the TrainState pytree (params, EMA target
encoder, optimizer state, step, the policy EMA when kept) via orbax StandardSave; `meta` a
small JSON dict (e.g. the last metrics). Orbax writes each step to a temporary folder and renames it when complete, so
`latest_step()` only ever sees complete checkpoints (a process killed mid-save leaves none
half-written behind for restore). The newest `keep` checkpoints are kept.

A save that fails (read-only folder, full disk) raises OSError after removing its temporary
folder; temporaries a killed process left behind are removed when the next Checkpointer opens
the folder (orbax `cleanup_tmp_directories`), so the next successful save leaves no debris.
"""

from __future__ import annotations

import glob
import os
import shutil

import jax
import orbax.checkpoint as ocp

from leevla_jax.training.state import TrainState


def _as_dict(state: TrainState) -> dict:
    d = {
        "step": state.step,
        "params": state.params,
        "target_params": state.target_params,
        "opt_state": state.opt_state,
    }
    if state.ema_params is not None:  # absent, not None, so runs without it keep their layout
        d["ema_params"] = state.ema_params
    return d


TMP_SUFFIX = ".orbax-checkpoint-tmp"


def latest_complete_step(directory: str) -> int | None:
    """The newest complete checkpoint in `directory`, None if there is none (the folder is not
    created when missing, unlike Checkpointer)."""
    if not os.path.isdir(directory):
        return None
    ckpt = Checkpointer(directory)
    try:
        return ckpt.latest_step()
    finally:
        ckpt.close()


class Checkpointer:
    def __init__(self, directory: str, keep: int = 3):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(
                max_to_keep=keep,
                create=True,
                cleanup_tmp_directories=True,
                enable_async_checkpointing=False,
            ),
        )

    def save(self, state: TrainState, meta: dict | None = None, *, force: bool = True) -> int:
        step = int(jax.device_get(state.step))
        try:
            self.manager.save(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardSave(_as_dict(state)), meta=ocp.args.JsonSave(meta or {})
                ),
                force=force,
            )
            self.manager.wait_until_finished()
        except OSError as e:
            for tmp in glob.glob(os.path.join(self.directory, f"{step}{TMP_SUFFIX}*")):
                shutil.rmtree(tmp, ignore_errors=True)
            raise OSError(
                e.errno,
                f"checkpoint of step {step} not written ({e.strerror or e})",
                e.filename or self.directory,
            ) from e
        return step

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.manager.all_steps())

    def restore(self, abstract_state: TrainState, step: int | None = None, shardings=None):
        """-> (state, meta) of `step` (default: the latest complete one). `abstract_state`:
        e.g. training.state.abstract_train_state(...) (gives structure, shapes, dtypes).
        shardings: where the arrays go, whatever mesh saved them: None = this process's first
        device (a run trained on 2 CPU devices loads in a 1-device evaluation), one
        jax.sharding.Sharding for every array, or a TrainState of them (sharding.fsdp_shardings)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no complete checkpoint in {self.directory}")
        if shardings is None:
            shardings = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
        abstract = _as_dict(abstract_state)
        if isinstance(shardings, jax.sharding.Sharding):
            shardings = jax.tree_util.tree_map(lambda _: shardings, abstract)
        else:
            shardings = _as_dict(shardings)
        target = jax.tree_util.tree_map(
            lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), abstract, shardings
        )
        out = self.manager.restore(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(target), meta=ocp.args.JsonRestore()
            ),
        )
        d = out["state"]
        state = TrainState(
            step=d["step"],
            params=d["params"],
            target_params=d["target_params"],
            opt_state=d["opt_state"],
            ema_params=d.get("ema_params"),
        )
        return state, dict(out["meta"] or {})

    def close(self):
        self.manager.close()
