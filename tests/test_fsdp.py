"""FSDP sharding rules (training/sharding.py, docs/PRETRAINED.md): every large-paper parameter's
sharding from `jax.eval_shape` on 8 forced host devices, a sharded `tiny` train step equal
to the unsharded one, and train.py's `--mesh fsdp` step of mini-paper lowered on 4 of them
(shapes only). Runs in a subprocess: the device-count flag must precede JAX's start."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from leevla_jax.training.sharding import P, fsdp_spec

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SLOW = bool(os.environ.get("LEEVLA_SLOW_TESTS"))


def test_rule_on_shapes():
    assert fsdp_spec((4096, 11008), 8) == P(None, "fsdp")  # largest divisible axis
    assert fsdp_spec((32000, 4096), 8) == P("fsdp", None)
    assert fsdp_spec((257, 32), 4, min_size=0) == P(None, "fsdp")  # 257 is prime
    assert fsdp_spec((4096,), 8) == P()  # small: replicated
    assert fsdp_spec((1, 256, 1024), 8) == P(None, None, "fsdp")
    assert fsdp_spec((7, 9), 4, min_size=0) == P()  # nothing divides
    assert fsdp_spec((), 4, min_size=0) == P()
    assert fsdp_spec((64, 64), 8, min_size=0) == P("fsdp", None)  # ties: first axis


_SCRIPT = textwrap.dedent("""
    import json, sys, dataclasses
    import jax, jax.numpy as jnp, numpy as np
    sys.path.insert(0, {tests!r})
    from test_training import make_batch, MC, TC, FAST
    from leevla_jax.config import SCALES, TRAIN_DEFAULTS, with_ablations
    from leevla_jax.training import create_train_state, make_train_step, abstract_train_state
    from leevla_jax.training.state import _create_fn
    from leevla_jax.training import sharding as shd
    assert jax.device_count() == 8, jax.devices()
    out = {{}}

    # 1. large-paper: every leaf of the train state, via eval_shape of the sharded init.
    mesh = shd.make_fsdp_mesh(8)
    cfg, tc = SCALES["large-paper"], TRAIN_DEFAULTS["large-paper"]
    abstract = abstract_train_state(cfg, tc)
    shardings = shd.fsdp_shardings(abstract, mesh)
    placed = jax.eval_shape(jax.jit(_create_fn(cfg, tc, 8), out_shardings=shardings),
                            jax.random.key(0))
    rows = []
    for (path, leaf) in jax.tree_util.tree_leaves_with_path(placed):
        rows.append([jax.tree_util.keystr(path), list(leaf.shape), str(leaf.dtype),
                     [a for a in leaf.sharding.spec] if leaf.sharding.spec else [],
                     list(leaf.sharding.shard_shape(leaf.shape))])
    out["large"] = rows

    # 2. tiny on a (2 data, 4 fsdp) mesh vs one device. "exact": the action loss only (no
    # k-means), two steps from step 1 (lr > 0; the 2nd Adam step is not just sign(g)).
    # "full": the whole LEEVLA loss, one sharded step. Its P2P / MC are not compared: k-means++
    # seeding samples from distances, so they move with the float summation order (the
    # UNsharded step's p2p already changes by ~1e-4 when MC is switched on, which only changes
    # XLA's fusion). Its action loss (same init, same augmentation key) must match "exact"'s.
    mesh = shd.make_fsdp_mesh(4)
    batch = make_batch(7, b=8)
    sb = shd.shard_batch_fsdp(batch, mesh)
    diff = lambda a, b: max(float(jnp.abs(x - y).max()) for x, y in zip(
        jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    for name, tc, steps in (("exact", with_ablations(TC, ["p2p", "mc"]), 2),
                            ("full", TC, 1))[:2 if {slow!r} else 1]:
        state = create_train_state(MC, tc, jax.random.key(0)).replace(step=jnp.int32(1))
        step = shd.shard_train_step_fsdp(make_train_step(MC, tc, jit=False), mesh,
                                         abstract_train_state(MC, tc), min_size=64,
                                         compiler_options=FAST)
        st = shd.shard_state_fsdp(state, mesh, min_size=64)
        compiled = step.lower(st, sb, jax.random.key(9)).compile()
        hlo = compiled.as_text()
        one = make_train_step(MC, tc, compiler_options=FAST) if name == "exact" else None
        s1, first, r = state, None, {{}}
        for i in range(steps):
            st, m2 = compiled(st, sb, jax.random.key(9 + i))
            first = first or {{k: float(v) for k, v in m2.items()}}
            if one is not None:
                s1, m1 = one(s1, batch, jax.random.key(9 + i))
                r["m1_first"] = r.get("m1_first") or {{k: float(v) for k, v in m1.items()}}
                r.update(m1={{k: float(v) for k, v in m1.items()}},
                         param_diff=diff(s1.params, st.params),
                         param_change=diff(s1.params, state.params),
                         opt_diff=diff(s1.opt_state, st.opt_state))
        kernel = st.params["backbone"]["layer_0"]["mlp"]["up_proj"]["kernel"]
        out[name] = dict(r, **{{
            "m2": {{k: float(v) for k, v in m2.items()}}, "m2_first": first,
            "kernel_shards": sorted({{tuple(s.data.shape) for s in kernel.addressable_shards}}),
            "kernel_shape": list(kernel.shape),
            "batch_devices": len(sb["actions"].sharding.device_set),
            "all_gather": "all-gather" in hlo,
            "reduce_scatter": "reduce-scatter" in hlo or "all-reduce" in hlo,
        }})

    # 3. mini-paper: train.py's --mesh fsdp train step on 4 devices (make_run_mesh, the batch
    # sharding), lowered from shapes only (nothing runs).
    cfg, tc = SCALES["mini-paper"], TRAIN_DEFAULTS["mini-paper"]
    mesh = shd.make_run_mesh("fsdp", devices=jax.devices()[:4])
    abstract = abstract_train_state(cfg, tc)
    sh = shd.fsdp_shardings(abstract, mesh)
    state = jax.tree_util.tree_map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s),
                                   abstract, sh)
    b, s, m = 4, cfg.image_size, 16
    bsh = shd.fsdp_batch_sharding(mesh)
    spec = {{"agentview_rgb": ((b, s, s, 3), np.uint8), "eye_in_hand_rgb": ((b, s, s, 3), np.uint8),
             "future_agentview_rgb": ((b, s, s, 3), np.uint8),
             "future_eye_in_hand_rgb": ((b, s, s, 3), np.uint8),
             "proprio": ((b, 8), np.float32), "actions": ((b, cfg.chunk, 7), np.float32),
             "action_mask": ((b, cfg.chunk), bool), "tokens": ((b, m), np.int32),
             "token_mask": ((b, m), bool)}}
    batch = {{k: jax.ShapeDtypeStruct(shape, dt, sharding=bsh) for k, (shape, dt) in spec.items()}}
    step = shd.shard_train_step_fsdp(make_train_step(cfg, tc, jit=False), mesh, abstract)
    lowered = step.lower(state, batch, jax.random.key(0))
    new_state, metrics = jax.eval_shape(step, state, batch, jax.random.key(0))
    up = new_state.params["backbone"]["layer_0"]["mlp"]["up_proj"]["kernel"]
    out["mini_paper"] = {{"hlo_chars": len(lowered.as_text()), "up_shape": list(up.shape),
                         "up_shard": list(sh.params["backbone"]["layer_0"]["mlp"]["up_proj"]["kernel"].shard_shape(up.shape)),
                         "mesh": dict(mesh.shape), "loss": list(metrics["loss"].shape)}}
    print(json.dumps(out))
""")


@pytest.fixture(scope="module")
def result():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=8"
    ).strip()
    env["PYTHONPATH"] = REPO + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, "-c", _SCRIPT.format(tests=os.path.join(REPO, "tests"), slow=SLOW)],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_large_paper_shardings(result):
    """Independent restatement of the rule on every leaf (params, EMA target, AdamW moments):
    >= 2^18 elements -> split 8 ways along its largest axis, else replicated; and what it buys."""
    rows = result["large"]
    total = sharded_bytes = per_device = 0
    n_params = 0
    for name, shape, dtype, spec, shard in rows:
        size = int(np.prod(shape, dtype=np.int64))
        nbytes = size * np.dtype(dtype).itemsize
        total += nbytes
        if size >= 2**18:
            axis = int(np.argmax(shape))  # every large-paper dim that is largest divides by 8
            assert shape[axis] % 8 == 0, name
            want = [None] * len(shape)
            want[axis] = "fsdp"
            assert spec == want, (name, shape, spec)
            assert shard == [s // 8 if i == axis else s for i, s in enumerate(shape)], name
            sharded_bytes += nbytes
            per_device += nbytes // 8
        else:
            assert spec in ([], [None] * len(shape)), (name, spec)
            assert shard == shape, name
            per_device += nbytes
        n_params += name.startswith(".params")
    assert n_params > 500  # the walk saw the whole model (32 + 23 + 26 blocks, heads, ...)
    assert sharded_bytes / total > 0.999
    assert per_device < total / 8 * 1.01  # ~ 1/8 of params + target + moments per device
    print(
        f"large-paper train state {total / 2**30:.1f} GiB, {per_device / 2**30:.2f} GiB per "
        "device on 8"
    )


def test_sharded_tiny_step_equals_unsharded(result):
    t = result["exact"]
    for k, v in t["m1"].items():
        assert t["m2"][k] == pytest.approx(v, rel=1e-5, abs=1e-7), k
    assert t["param_change"] > 1e-4  # the steps did move the parameters
    assert t["param_diff"] < 1e-6 and t["opt_diff"] < 1e-6
    # The up-projection kernel [32, 64] really lives in 4 slices of [32, 16] ...
    assert t["kernel_shape"] == [32, 64] and t["kernel_shards"] == [[32, 16]]
    # ... the batch is spread over all 8 devices, and XLA gathers weights / reduces grads.
    assert t["batch_devices"] == 8 and t["all_gather"] and t["reduce_scatter"]


@pytest.mark.skipif(
    not SLOW, reason="compiles the sharded full LEEVLA step (~30 s); set LEEVLA_SLOW_TESTS=1"
)
def test_sharded_full_leevla_step(result):
    """The whole loss (decoder, k-means, P2P, MC) partitions and runs; its action loss equals the
    one-device step's (see the script for why P2P / MC are not compared)."""
    t, ref = result["full"], result["exact"]["m1_first"]
    assert t["m2"]["action"] == pytest.approx(ref["action"], rel=1e-5)
    assert {"p2p", "mc", "beta_mean"} <= set(t["m2"])
    assert all(np.isfinite(v) for v in t["m2"].values())
    assert t["all_gather"] and t["kernel_shards"] == [[32, 16]]


def test_mini_paper_fsdp_step_lowers(result):
    """train.py's --mesh fsdp train step (make_run_mesh, fsdp_batch_sharding,
    shard_train_step_fsdp) for mini-paper on 4 devices: it lowers, the up-projection is split 4
    ways, the loss is a scalar. Its tiny run end to end is tests/test_mesh_cli.py's."""
    r = result["mini_paper"]
    assert r["mesh"] == {"data": 1, "fsdp": 4}
    assert r["hlo_chars"] > 0 and r["loss"] == []
    assert r["up_shape"] == [896, 4864] and r["up_shard"] == [896, 4864 // 4]
