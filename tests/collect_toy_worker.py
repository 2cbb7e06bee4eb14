"""A `--workers` child for tests/test_collect_parallel.py: `leevla_jax.data.collect.main` on the toy
point-mass env of tests/test_collect.py (task "broken" has no env, to make a worker fail)."""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from envs.xla import set_mjx_flag  # noqa: E402

set_mjx_flag()

from leevla_jax.data import collect  # noqa: E402
from test_collect import SUITES, _make  # noqa: E402  (this script's folder is on sys.path)


def make(task, **kw):
    if task == "broken":
        raise ValueError("no env for task 'broken'")
    return _make(task, **kw)


if __name__ == "__main__":
    sys.exit(collect.main(sys.argv[1:], make_env=make, suites={"toy": SUITES["toy"] + ["broken"]}))
