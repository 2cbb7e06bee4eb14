"""train.py's --mesh: the choices, and (LEEVLA_SLOW_TESTS=1) on 4 host-platform CPU devices (a
subprocess: the device-count flag must precede JAX's start) `--mesh fsdp` trains the same tiny
run as one device (action loss only: k-means++ seeding would amplify float summation-order
noise). By default the same property is checked a step down, in tests/test_fsdp.py's 8-device
subprocess (already paid for there): the sharded tiny step equals the unsharded one, and
mini-paper's `--mesh fsdp` step lowers with its parameters sharded (docs/TESTING.md)."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from leevla_jax.training import sharding as shd

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

_SCRIPT = textwrap.dedent("""
    import json, os, sys
    sys.path[:0] = [{repo!r}, {tests!r}]
    import jax, numpy as np
    assert jax.device_count() == 4, jax.devices()
    import train
    from test_bad_inputs import write_cache, TASK
    from leevla_jax.evaluation.trained_run import load_run
    root, tmp = sys.argv[1], sys.argv[2]
    write_cache(root)
    out = {{}}
    flags = ["--scale", "tiny", "--tasks", TASK, "--demos", "2", "--steps", "2",
             "--eval-episodes", "0", "--data", root, "--no-progress", "--no-p2p", "--no-mc"]
    params = {{}}
    for mesh, extra in (("single", []), ("fsdp", ["--fsdp", "2"])):  # (2 data, 2 fsdp)
        run = os.path.join(tmp, mesh)
        assert train.main(flags + ["--out", run, "--mesh", mesh, *extra]) == 0
        params[mesh] = load_run(run).params
        out[mesh + "_loss"] = [json.loads(l)["loss"] for l in open(os.path.join(run, "metrics.jsonl"))]
    out["param_diff"] = max(float(np.abs(np.asarray(a) - np.asarray(b)).max()) for a, b in zip(
        jax.tree_util.tree_leaves(params["single"]), jax.tree_util.tree_leaves(params["fsdp"])))

    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mesh")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    ).strip()
    out = subprocess.run(
        [
            sys.executable,
            "-c",
            _SCRIPT.format(repo=REPO, tests=os.path.join(REPO, "tests")),
            str(tmp / "data"),
            str(tmp),
        ],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="two train.py runs in a 4-device subprocess (~40 s on 2 cores); the "
    "sharded step is tests/test_fsdp.py's; set LEEVLA_SLOW_TESTS=1",
)
def test_fsdp_run_equals_single_device(result):
    assert len(result["fsdp_loss"]) == len(result["single_loss"]) == 2
    for a, b in zip(result["fsdp_loss"], result["single_loss"]):
        assert abs(a - b) <= 1e-5 * max(1.0, abs(b))
    assert result["param_diff"] < 1e-5


def test_make_run_mesh_choices():
    import jax

    devices = jax.devices()[:1]
    assert shd.make_run_mesh("auto", devices=devices) is None
    assert shd.make_run_mesh("single", devices=devices) is None
    assert shd.make_run_mesh("data", devices=devices).axis_names == ("data",)
    assert shd.make_run_mesh("fsdp", devices=devices).axis_names == ("data", "fsdp")
    with pytest.raises(ValueError, match="--fsdp 3: must be >= 1 and divide the 1 devices"):
        shd.make_run_mesh("fsdp", 3, devices=devices)
    with pytest.raises(ValueError, match="--fsdp 2: only with --mesh fsdp"):
        shd.make_run_mesh("data", 2, devices=devices)


def test_cpu_devices_run_equals_one_device(tmp_path):
    """`--cpu-devices 2` (a train.py subprocess: JAX's device count is fixed at its start) trains
    data parallel over two CPU devices, and its run equals one device's (this process) up to
    float summation order; its checkpoint loads in a one-device process."""
    import numpy as np

    import jax

    sys.path.insert(0, os.path.join(REPO, "tests"))
    import train
    from test_bad_inputs import TASK, write_cache

    from leevla_jax.evaluation.trained_run import load_run

    data = tmp_path / "data"
    write_cache(str(data))
    flags = ["--scale", "tiny", "--tasks", TASK, "--demos", "2", "--steps", "2"]
    flags += ["--eval-episodes", "0", "--data", str(data), "--no-progress", "--no-p2p", "--no-mc"]
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    two = subprocess.run(
        [sys.executable, "train.py", *flags, "--out", str(tmp_path / "two"), "--cpu-devices", "2"],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert two.returncode == 0, two.stderr[-3000:]
    assert "training on 2 cpu device(s), --mesh auto" in two.stdout
    assert train.main(flags + ["--out", str(tmp_path / "one")]) == 0
    config = json.loads((tmp_path / "two" / "config.json").read_text())
    assert config["mesh"]["cpu_devices"] == 2

    def losses(run):
        return [json.loads(line)["loss"] for line in open(tmp_path / run / "metrics.jsonl")]

    assert losses("two") == pytest.approx(losses("one"), rel=1e-5)
    one, two_run = load_run(str(tmp_path / "one")), load_run(str(tmp_path / "two"))
    diffs = jax.tree_util.tree_map(
        lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()), one.params, two_run.params
    )
    assert max(jax.tree_util.tree_leaves(diffs)) < 1e-5
