"""The LIBERO evaluation protocol (SPEC §7), as data.

- 10 tasks × `episodes` episodes per suite, `seeds` repetitions; episode i of a task under seed s
  starts from initial state i of a fixed per-seed list: the reset key
  fold_in(fold_in(key(seed), crc32(task name)), i). Same seed → same initial states, whichever
  evaluator (jitted or Python loop) runs them, in whatever batch order.
- `wait_steps` steps of the dummy action [0, 0, 0, 0, 0, 0, −1] first (objects settle).
- The policy is queried when its chunk is used up; the whole chunk is executed (T = 8).
- An episode may take up to wait_steps + env.max_steps control steps (env.max_steps: the task's
  longest expert episode plus a margin, see docs/ENVS.md); success is latched the first time the
  task predicate holds within that limit. A diverged simulation counts as a failure.
"""

from __future__ import annotations

import dataclasses
import zlib

import jax
import numpy as np

DUMMY_ACTION = np.array([0, 0, 0, 0, 0, 0, -1], np.float32)
# Envs per vmapped MJX call: more than ~128 deadlocks on the 2-core CPU (SPEC §9).
MAX_BATCH = 128


@dataclasses.dataclass(frozen=True)
class EvalProtocol:
    episodes: int = 50
    seeds: tuple[int, ...] = (0, 1, 2)
    wait_steps: int = 10
    batch_size: int = MAX_BATCH

    def __post_init__(self):
        if self.episodes < 1 or not self.seeds or self.wait_steps < 0:
            raise ValueError(f"EvalProtocol: need episodes >= 1, at least one seed and "
                             f"wait_steps >= 0, got {self}")
        if not 1 <= self.batch_size <= MAX_BATCH:
            raise ValueError(f"EvalProtocol.batch_size must be in [1, {MAX_BATCH}] (SPEC §9), "
                             f"got {self.batch_size}")

    def to_json(self) -> dict:
        return {"episodes": self.episodes, "seeds": list(self.seeds), "wait_steps": self.wait_steps,
                "dummy_action": DUMMY_ACTION.tolist(), "chunk_executed_whole": True,
                "initial_state_key": "fold_in(fold_in(key(seed), crc32(task)), episode)"}


def task_key_id(task: str) -> int:
    return zlib.crc32(task.encode("utf-8")) & 0x7FFFFFFF


def initial_state_keys(task: str, seed: int, episodes: int):
    """Reset keys [episodes] of one task under one seed (the fixed per-seed initial states)."""
    base = jax.random.fold_in(jax.random.key(seed), task_key_id(task))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(np.arange(episodes))
