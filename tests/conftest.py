"""Test configuration shared by the whole suite.

The XLA CPU flag must be set before JAX initializes its backend (SPEC §9): it makes MJX 5-60x
faster on CPU. Tests run on float32 CPU with a fixed number of host devices.

Compiles dominate the suite's time, and many tests compile the same program (the `tiny` train
step in-process and in train.py / worker subprocesses, each `train.main` call jitting anew). So
the session gets JAX's persistent compilation cache in a fresh temporary folder, inherited by
the subprocesses through the environment and deleted at exit: every distinct program is
compiled once per session, nothing survives to the next one (a run times a fresh clone). A
cached executable is the one XLA compiled, so results are bitwise those of a fresh compile.
A JAX_COMPILATION_CACHE_DIR already set is used as it is and kept (docs/TESTING.md).
"""

import atexit
import os
import shutil
import tempfile

# Before any import of JAX (importing the envs package imports it): JAX reads the variable then.
if not os.environ.get("JAX_COMPILATION_CACHE_DIR"):
    _cache = tempfile.mkdtemp(prefix="leevla-jax-test-cache-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache

from envs.xla import set_mjx_flag  # noqa: E402

set_mjx_flag()

# The files whose compiles take longest, longest first (session 15's per-file durations). With
# `-n auto --dist loadfile --no-loadscope-reorder` (pyproject.toml) each xdist worker takes the
# next whole file in this order when it is free: the long files start first instead of being
# the suite's tail (xdist's default order is by the number of tests in a file).
LONGEST_FIRST = (
    "test_train_cli.py",
    "test_envs.py",
    "test_training.py",
    "test_evaluation.py",
    "test_clutter.py",
    "test_fsdp.py",
    "test_pretrained.py",
    "test_losses.py",
    "test_multiprocess.py",
    "test_render.py",
    "test_model.py",
)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: files stay whole
