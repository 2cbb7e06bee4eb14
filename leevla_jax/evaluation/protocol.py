"""The LIBERO evaluation protocol (SPEC §7), as data.

- 10 tasks × `episodes` episodes per suite, `seeds` repetitions; episode i of a task under seed s
  starts from initial state i of a fixed per-seed list: the reset key
  fold_in(fold_in(key(seed), crc32(task name)), i). Same seed → same initial states, whichever
  evaluator (jitted or Python loop) runs them, in whatever batch order.
- `wait_steps` steps of the dummy action [0, 0, 0, 0, 0, 0, −1] first (objects settle).
- The policy is queried when its chunk is used up; the whole chunk is executed (T = 8). This is
  the default; two evaluation options change it (issue 17): `replan_every = k` (1 <= k <= T)
  re-queries the policy every k steps and executes the first k actions of the newest chunk;
  `temporal_ensemble = m` (>= 0) executes ACT's temporal ensemble (Zhao et al. 2023): the
  normalized exp(-m·i)-weighted mean of every chunk predicted so far that covers the step, i = 0
  for the oldest, the policy then queried every `replan_every` steps (default 1).
- An episode may take up to wait_steps + env.max_steps control steps (env.max_steps: the task's
  longest expert episode plus a margin, see docs/ENVS.md); success is latched the first time the
  task predicate holds within that limit. A diverged simulation counts as a failure.
"""

from __future__ import annotations

import dataclasses
import math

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
    # None: query when the chunk is used up (the whole chunk T; the LIBERO / OpenVLA-OFT default).
    replan_every: int | None = None
    # None: off; else ACT's m: weights exp(-m * i), i = 0 for the oldest covering prediction.
    temporal_ensemble: float | None = None

    def __post_init__(self):
        if self.episodes < 1 or not self.seeds or self.wait_steps < 0:
            raise ValueError(
                f"EvalProtocol: need episodes >= 1, at least one seed and "
                f"wait_steps >= 0, got {self}"
            )
        if not 1 <= self.batch_size <= MAX_BATCH:
            raise ValueError(
                f"EvalProtocol.batch_size must be in [1, {MAX_BATCH}] (SPEC §9), "
                f"got {self.batch_size}"
            )
        check_execution(self.replan_every, self.temporal_ensemble)

    def query_interval(self, chunk: int) -> int:
        """Control steps between two policy queries for a policy predicting `chunk` actions."""
        return query_interval(chunk, self.replan_every, self.temporal_ensemble)

    def to_json(self, chunk: int | None = None) -> dict:
        """The protocol as results.json records it; `chunk` (the policy's T), when given, adds
        T and the resolved query interval. Readers of older files (without the execution keys)
        should use .get: a missing key means the default (whole chunk, no ensembling)."""
        out = {
            "episodes": self.episodes,
            "seeds": list(self.seeds),
            "wait_steps": self.wait_steps,
            "dummy_action": DUMMY_ACTION.tolist(),
            "replan_every": self.replan_every,
            "temporal_ensemble": self.temporal_ensemble,
            "initial_state_key": "fold_in(fold_in(key(seed), crc32(task)), episode)",
        }
        if chunk is None:
            whole = self.replan_every is None and self.temporal_ensemble is None
        else:
            out["chunk"] = int(chunk)
            out["query_interval"] = self.query_interval(chunk)
            whole = out["query_interval"] == chunk and self.temporal_ensemble is None
        out["chunk_executed_whole"] = whole
        return out


def check_execution(replan_every, temporal_ensemble) -> None:
    """Chunk-independent checks of the two execution options (ValueError naming the field)."""
    if replan_every is not None and (
        isinstance(replan_every, bool)
        or not isinstance(replan_every, (int, np.integer))
        or replan_every < 1
    ):
        raise ValueError(
            f"EvalProtocol.replan_every must be an integer >= 1 (or None: the whole "
            f"chunk), got {replan_every!r}"
        )
    if temporal_ensemble is not None:
        try:
            m = float(temporal_ensemble)
        except (TypeError, ValueError):
            m = math.nan
        if isinstance(temporal_ensemble, bool) or not math.isfinite(m) or m < 0:
            raise ValueError(
                f"EvalProtocol.temporal_ensemble must be a finite number >= 0 (ACT's "
                f"m; or None: off), got {temporal_ensemble!r}"
            )


def query_interval(
    chunk: int, replan_every: int | None = None, temporal_ensemble: float | None = None
) -> int:
    """k: the policy is queried every k control steps. The whole chunk (k = T) by default,
    1 with temporal ensembling unless replan_every says otherwise; 1 <= k <= T."""
    check_execution(replan_every, temporal_ensemble)
    if replan_every is None:
        return 1 if temporal_ensemble is not None else int(chunk)
    if replan_every > chunk:
        raise ValueError(
            f"EvalProtocol.replan_every must be in [1, chunk = {chunk}] (the policy "
            f"predicts {chunk} actions per query), got {replan_every}"
        )
    return int(replan_every)


def initial_state_keys(task: str, seed: int, episodes: int):
    """Reset keys [episodes] of one task under one seed (the fixed per-seed initial states)."""
    from envs.tasks import task_key_id  # lazily: envs imports mujoco

    base = jax.random.fold_in(jax.random.key(seed), task_key_id(task))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(np.arange(episodes))
