"""Worker of tests/test_multiprocess.py: one process of a data-parallel `tiny` training run.

    python tests/multiprocess_worker.py COORDINATOR NUM_PROCESSES PROCESS_ID OUT.npz

NUM_PROCESSES = 1 trains the same global batch in a single process (the reference). Every
process writes its final parameters (replicated, so each holds a full copy) to OUT.npz.
"""

import os
import sys

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import numpy as np  # noqa: E402

STEPS, GLOBAL_BATCH, TOKENS = 2, 4, 8
# XLA -O0, as the model tests use: the three processes' compiles are most of the test's time.
FAST = {"xla_backend_optimization_level": 0}


def synthetic_batch(cfg, step: int) -> dict:
    """The global batch of a step: deterministic in (step), independent of the process."""
    rng = np.random.default_rng([7, step])
    s, b = cfg.image_size, GLOBAL_BATCH
    img = lambda: rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
    return {
        "agentview_rgb": img(),
        "eye_in_hand_rgb": img(),
        "future_agentview_rgb": img(),
        "future_eye_in_hand_rgb": img(),
        "proprio": rng.uniform(-1, 1, (b, 8)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (b, cfg.chunk, 7)).astype(np.float32),
        "action_mask": np.ones((b, cfg.chunk), bool),
        "tokens": rng.integers(1, 257, (b, TOKENS)).astype(np.int32),
        "token_mask": np.ones((b, TOKENS), bool),
    }


def main(coordinator: str, num_processes: int, process_id: int, out: str) -> None:
    if num_processes > 1:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)
    from leevla_jax.config import TRAIN_DEFAULTS, get_scale
    from leevla_jax.training.loop import train
    from leevla_jax.training.sharding import make_mesh

    cfg, tcfg = get_scale("tiny"), TRAIN_DEFAULTS["tiny"]
    local = GLOBAL_BATCH // num_processes

    def batch(step):
        full = synthetic_batch(cfg, step)
        return {k: v[process_id * local : (process_id + 1) * local] for k, v in full.items()}

    mesh = make_mesh() if num_processes > 1 else None
    losses = []
    state, _ = train(
        cfg,
        tcfg,
        batch,
        num_steps=STEPS,
        num_tokens=TOKENS,
        mesh=mesh,
        on_metrics=lambda step, m: losses.append(m["loss"]),
        compiler_options=FAST,
    )
    leaves = jax.tree_util.tree_leaves_with_path(state.params)
    arrays = {jax.tree_util.keystr(p): np.asarray(x.addressable_data(0)) for p, x in leaves}
    arrays["__losses__"] = np.asarray(losses)
    np.savez(out, **arrays)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4])
