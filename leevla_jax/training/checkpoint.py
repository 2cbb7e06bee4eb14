"""Orbax checkpoints of the train state (SPEC §6; no pickle).

Layout: <dir>/<step>/{state, meta}: `state` is the TrainState pytree (params, EMA target
encoder, optimizer state, step) via orbax StandardSave; `meta` a small JSON dict (e.g. the
last metrics). Orbax writes each step to a temporary folder and renames it when complete, so
`latest_step()` only ever sees complete checkpoints (a process killed mid-save leaves none
half-written behind for restore). The newest `keep` checkpoints are kept.
"""

from __future__ import annotations

import os

import jax
import orbax.checkpoint as ocp

from leevla_jax.training.state import TrainState


def _as_dict(state: TrainState) -> dict:
    return {"step": state.step, "params": state.params, "target_params": state.target_params,
            "opt_state": state.opt_state}


class Checkpointer:
    def __init__(self, directory: str, keep: int = 3):
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}")
        self.directory = os.path.abspath(directory)
        self.manager = ocp.CheckpointManager(
            self.directory,
            options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                                 enable_async_checkpointing=False))

    def save(self, state: TrainState, meta: dict | None = None, *, force: bool = True) -> int:
        step = int(jax.device_get(state.step))
        self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_as_dict(state)),
            meta=ocp.args.JsonSave(meta or {})), force=force)
        self.manager.wait_until_finished()
        return step

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.manager.all_steps())

    def restore(self, abstract_state: TrainState, step: int | None = None):
        """-> (state, meta) of `step` (default: the latest complete one). `abstract_state`:
        e.g. training.state.abstract_train_state(...) (gives structure, shapes, dtypes)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no complete checkpoint in {self.directory}")
        target = jax.tree_util.tree_map(
            lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), _as_dict(abstract_state))
        out = self.manager.restore(step, args=ocp.args.Composite(
            state=ocp.args.StandardRestore(target), meta=ocp.args.JsonRestore()))
        d = out["state"]
        state = TrainState(step=d["step"], params=d["params"], target_params=d["target_params"],
                           opt_state=d["opt_state"])
        return state, dict(out["meta"] or {})

    def close(self):
        self.manager.close()
