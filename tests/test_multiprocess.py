"""Multi-host data parallelism over loopback (SPEC §6): two local processes joined by
`jax.distributed.initialize` train `tiny` for two steps on halves of the same global batch and
end with identical parameters; their losses are those of one process training on the whole
batch, and their parameters agree with its parameters to within Adam's rounding."""

import os
import socket
import subprocess
import sys

import numpy as np

WORKER = os.path.join(os.path.dirname(os.path.abspath(__file__)), "multiprocess_worker.py")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(coordinator, n, outs):
    # One CPU device per process (no forced host device count): the mesh spans the processes.
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_use_fusion_emitters=false")
    return [
        subprocess.Popen(
            [sys.executable, WORKER, coordinator, str(n), str(i), str(outs[i])],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        )
        for i in range(n)
    ]


def _finish(procs, outs):
    logs = []
    for p in procs:
        try:
            out, _ = p.communicate(timeout=400)
        except subprocess.TimeoutExpired:
            for q in procs:
                q.kill()
            raise
        logs.append(out.decode(errors="replace")[-3000:])
    for p, log in zip(procs, logs):
        assert p.returncode == 0, log
    return [dict(np.load(o)) for o in outs]


def test_two_processes_train_identically(tmp_path):
    # The single-process reference runs beside the pair (it shares nothing with them): the
    # three processes' imports and compiles overlap instead of queueing.
    outs_two, outs_one = [tmp_path / "p0.npz", tmp_path / "p1.npz"], [tmp_path / "single.npz"]
    procs_two = _start(f"127.0.0.1:{_free_port()}", 2, outs_two)
    procs_one = _start("unused", 1, outs_one)
    *two, one = _finish(procs_two + procs_one, outs_two + outs_one)
    assert set(two[0]) == set(two[1]) == set(one)
    for name in one:
        np.testing.assert_array_equal(two[0][name], two[1][name], err_msg=name)
        # The gradient all-reduce sums in another order than one process does, and Adam's
        # g / sqrt(v) turns float32 rounding of near-zero gradients into differences up to
        # the size of one update (lr <= 3e-4 per step here).
        np.testing.assert_allclose(two[0][name], one[name], atol=6e-4, err_msg=name)
    # Step 0 sees the same parameters: the same loss. Step 1 inherits those rounding
    # differences (and k-means' discrete choices on top).
    np.testing.assert_allclose(two[0]["__losses__"][0], one["__losses__"][0], rtol=1e-6)
    np.testing.assert_allclose(two[0]["__losses__"][1], one["__losses__"][1], rtol=1e-3)
    assert two[0]["__losses__"].shape == (2,) and np.all(np.isfinite(one["__losses__"]))
