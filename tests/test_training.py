"""Training step (SPEC §6): metrics and total loss, EMA update and no gradient into the target
encoder, ablation switches (term absent + zero gradient contribution), determinism, overfitting
one batch, checkpoint round trip + resume, NaN detection, data-parallel == single device.
Tiny scale; compiled functions shared through module fixtures."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from leevla_jax.config import SCALES, TRAIN_DEFAULTS, with_ablations
from leevla_jax.data import tokenizer
from leevla_jax.model import Policy
from leevla_jax.training import (
    Checkpointer,
    NonFiniteLossError,
    abstract_train_state,
    create_train_state,
    make_loss_fn,
    make_train_step,
    train,
)

MC = SCALES["tiny"]
# The policy EMA on, so that every step, checkpoint and sharding test here carries it too.
TC = dataclasses.replace(TRAIN_DEFAULTS["tiny"], policy_ema=0.5)
B, M = 4, 16
FAST = {"xla_backend_optimization_level": 0}
REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def make_batch(seed=0, b=B):
    rng = np.random.default_rng(seed)
    s = MC.image_size
    img = lambda: rng.integers(0, 256, (b, s, s, 3), dtype=np.uint8)
    texts = ["open the drawer", "press the button", "place on plate", "push"]
    ids, mask = zip(*[tokenizer.encode(texts[i % 4], M) for i in range(b)])
    action_mask = np.ones((b, MC.chunk), bool)
    action_mask[0, -1] = False
    actions = rng.uniform(-1, 1, (b, MC.chunk, MC.action_dim)).astype(np.float32)
    actions[..., -1] = rng.integers(0, 2, (b, MC.chunk))
    return {
        "agentview_rgb": img(),
        "eye_in_hand_rgb": img(),
        "future_agentview_rgb": img(),
        "future_eye_in_hand_rgb": img(),
        "proprio": rng.uniform(-1, 1, (b, 8)).astype(np.float32),
        "actions": actions,
        "action_mask": action_mask,
        "tokens": np.stack(ids),
        "token_mask": np.stack(mask),
    }


@pytest.fixture(scope="module")
def batch():
    return make_batch(0)


@pytest.fixture(scope="module")
def state0():
    return create_train_state(MC, TC, jax.random.key(0))


@pytest.fixture(scope="module")
def step_fn():
    return make_train_step(MC, TC, compiler_options=FAST)


@pytest.fixture(scope="module")
def full_grad():
    """Gradient of the full config's total wrt (params, target_params), λ's as traced input."""
    loss_fn = make_loss_fn(MC, TC)
    return jax.jit(
        jax.grad(lambda p, t, b, k, w: loss_fn(p, t, b, k, w)[0], argnums=(0, 1)),
        compiler_options=FAST,
    )


def _leaves_close(a, b, **kw):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), **kw)


# ---- the step ----------------------------------------------------------------------------------


def test_step_metrics_total_and_ema(state0, step_fn, batch):
    s1, m = step_fn(state0, batch, jax.random.key(1))
    m = {k: float(v) for k, v in m.items()}
    assert set(m) == {"action", "p2p", "mc", "loss", "grad_norm", "lr", "beta_mean", "theta_mean"}
    assert all(np.isfinite(v) for v in m.values())
    assert m["loss"] == pytest.approx(
        TC.lambda_action * m["action"] + TC.lambda_p2p * m["p2p"] + TC.lambda_mc * m["mc"], rel=1e-5
    )
    assert 0.5 <= m["beta_mean"] <= 1.0  # β = sigmoid(ω θ) with θ >= 0
    assert m["lr"] == 0.0 and int(s1.step) == 1  # warmup starts at 0
    # EMA: target' = decay * target + (1 - decay) * online'
    d = TC.ema_decay
    ref = jax.tree_util.tree_map(
        lambda t, o: d * np.asarray(t) + (1 - d) * np.asarray(o),
        state0.target_params,
        s1.params["vision"],
    )
    _leaves_close(s1.target_params, ref, rtol=1e-6, atol=1e-7)
    s2, m2 = step_fn(s1, batch, jax.random.key(2))
    assert float(m2["lr"]) > 0
    moved = [
        np.abs(np.asarray(a) - np.asarray(b)).max()
        for a, b in zip(jax.tree_util.tree_leaves(s2.params), jax.tree_util.tree_leaves(s1.params))
    ]
    assert max(moved) > 0


def test_policy_ema_tracks_params(state0, step_fn, batch):
    """TrainConfig.policy_ema (on in this module's TC): ema' = d * ema + (1 - d) * params' after
    every step (NumPy), starting from the initial params; the checkpoint round trip below
    restores it."""
    d = TC.policy_ema
    _leaves_close(state0.ema_params, state0.params, rtol=0, atol=0)
    s, ref = state0, jax.tree_util.tree_map(np.asarray, state0.params)
    for i in range(2):
        s, _ = step_fn(s, batch, jax.random.key(1 + i))
        ref = jax.tree_util.tree_map(lambda e, p: d * e + (1 - d) * np.asarray(p), ref, s.params)
        _leaves_close(s.ema_params, ref, rtol=1e-6, atol=1e-7)


def test_deterministic(state0, step_fn, batch):
    runs = []
    for _ in range(2):
        s, out = create_train_state(MC, TC, jax.random.key(0)), []
        for i in range(2):
            s, m = step_fn(s, batch, jax.random.key(10 + i))
            out.append({k: float(v) for k, v in m.items()})
        runs.append((out, s))
    assert runs[0][0] == runs[1][0]
    _leaves_close(runs[0][1].params, runs[1][1].params, rtol=0, atol=0)


def test_ema_target_receives_no_gradient(state0, full_grad, batch):
    g_params, g_target = full_grad(
        state0.params, state0.target_params, batch, jax.random.key(3), {}
    )
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(g_target))
    # ... while the online encoder and the decoder do get gradients.
    assert max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g_params["vision"])) > 0
    assert max(float(jnp.abs(x).max()) for x in jax.tree_util.tree_leaves(g_params["decoder"])) > 0


# ---- ablation switches ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "disabled,zeroed",
    [
        (("mc",), {"mc": 0.0}),
        (("p2p",), {"p2p": 0.0}),
        (("p2p", "mc"), {"p2p": 0.0, "mc": 0.0}),
    ],
)
def test_switch_removes_term(state0, full_grad, batch, disabled, zeroed):
    """Switched-off term: absent from the metrics, and the gradient equals the full model's
    gradient with that term's weight set to zero (its contribution is exactly removed)."""
    cfg = with_ablations(TC, disabled)
    loss_fn = make_loss_fn(MC, cfg)
    key = jax.random.key(4)
    # One compile for the metrics and the gradient.
    (_, m), g = jax.jit(jax.value_and_grad(loss_fn, has_aux=True), compiler_options=FAST)(
        state0.params, state0.target_params, batch, key
    )
    g_ref, _ = full_grad(state0.params, state0.target_params, batch, key, zeroed)
    _leaves_close(g, g_ref, rtol=2e-4, atol=1e-6)
    for name in disabled:
        assert name not in m
    if set(disabled) == {"p2p", "mc"}:
        # Decoder (and target encoder, k-means) skipped entirely: no gradient, no β metric.
        assert "beta_mean" not in m
        assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree_util.tree_leaves(g["decoder"]))
        assert float(m["loss"]) == pytest.approx(TC.lambda_action * float(m["action"]))


def _np_p2p(pred, target, assign, beta, alpha):
    """Plain-loop NumPy L_P2P of one sample (paper Eq. obs_pred)."""
    terms = []
    for c in np.unique(assign):
        idx = np.where(assign == c)[0]
        cos = [
            pred[j]
            @ target[j]
            / max(np.linalg.norm(pred[j]), 1e-8)
            / max(np.linalg.norm(target[j]), 1e-8)
            for j in idx
        ]
        terms.append(np.mean([(alpha + beta[j]) * (1 - cos[i]) for i, j in enumerate(idx)]))
    return np.mean(terms)


def _internals(cfg, state0, batch):
    f = jax.jit(make_loss_fn(MC, cfg, with_internals=True), compiler_options=FAST)
    _, (m, x) = f(state0.params, state0.target_params, batch, jax.random.key(5))
    return {k: float(v) for k, v in m.items()}, jax.tree_util.tree_map(np.asarray, x)


def test_switches_dpp_sdg_alpha_reorder(state0, batch):
    n = MC.num_vision_tokens
    # w/o SDG, w/o α, w/o reorder: β = sigmoid(θ), α = 0, raster order.
    m, x = _internals(with_ablations(TC, ["sdg", "alpha", "reorder"]), state0, batch)
    np.testing.assert_array_equal(x["perm"], np.broadcast_to(np.arange(n), (B, n)))
    np.testing.assert_allclose(x["beta"], 1 / (1 + np.exp(-x["theta"])), rtol=1e-5)
    np.testing.assert_allclose(x["omega"], 1.0)
    ref = np.mean(
        [_np_p2p(x["pred"][i], x["v_tT"][i], x["assign"][i], x["beta"][i], 0.0) for i in range(B)]
    )
    assert m["p2p"] == pytest.approx(ref, rel=1e-4)
    # θ = 1 - cos(v_t, v_tT) of the target encoder's features.
    cos = (
        np.sum(x["v_t"] * x["v_tT"], -1)
        / np.linalg.norm(x["v_t"], axis=-1)
        / np.linalg.norm(x["v_tT"], axis=-1)
    )
    np.testing.assert_allclose(x["theta"], 1 - cos, atol=1e-5)
    # w/o DPP (and hence SDG): weights are α alone.
    m, x = _internals(with_ablations(TC, ["dpp"]), state0, batch)
    np.testing.assert_array_equal(x["beta"], 0.0)
    assert m["beta_mean"] == 0.0
    ref = np.mean(
        [_np_p2p(x["pred"][i], x["v_tT"][i], x["assign"][i], x["beta"][i], 1.0) for i in range(B)]
    )
    assert m["p2p"] == pytest.approx(ref, rel=1e-4)
    # Reorder on (as by default): perm is a permutation of each sample's tokens, not raster.
    assert all(sorted(p) == list(range(n)) for p in x["perm"])
    assert any((p != np.arange(n)).any() for p in x["perm"])


def test_aux_batch_is_the_aux_losses_of_the_first_samples(state0, batch):
    """TrainConfig.aux_batch = n: L_P2P, L_MC and β are those of the batch's first n samples
    taken as a batch of their own (and L_P2P the plain-loop NumPy mean over those n), while
    L_action is still the whole batch's."""
    n = 2
    plain = dataclasses.replace(TC, augment=False)  # per-sample augmentation draws depend on B
    m_sub, x_sub = _internals(dataclasses.replace(plain, aux_batch=n), state0, batch)
    m_head, x_head = _internals(plain, state0, {k: v[:n] for k, v in batch.items()})
    for k in ("p2p", "mc", "beta_mean", "theta_mean"):
        assert m_sub[k] == pytest.approx(m_head[k], rel=1e-5), k
    # L_action: the plain-loop masked L1 over all B samples, not the first n.
    per_sample = [
        np.sum(np.abs(x_sub["actions"][i] - batch["actions"][i]), -1)[
            batch["action_mask"][i]
        ].mean()
        for i in range(B)
    ]
    assert x_sub["actions"].shape[0] == B
    assert m_sub["action"] == pytest.approx(np.mean(per_sample), rel=1e-5)
    assert x_sub["v_tT"].shape[0] == n and x_sub["beta"].shape[0] == n
    np.testing.assert_allclose(x_sub["pred"], x_head["pred"], rtol=1e-4, atol=1e-6)
    ref = np.mean(
        [
            _np_p2p(x_sub["pred"][i], x_sub["v_tT"][i], x_sub["assign"][i], x_sub["beta"][i], 1.0)
            for i in range(n)
        ]
    )
    assert m_sub["p2p"] == pytest.approx(ref, rel=1e-4)
    with pytest.raises(ValueError, match="aux_batch 5 exceeds"):
        make_loss_fn(MC, dataclasses.replace(TC, aux_batch=5))(
            state0.params, state0.target_params, batch, jax.random.key(5)
        )


# ---- overfitting, checkpoints, NaN ---------------------------------------------------------------


def test_overfit_single_batch(batch):
    cfg = dataclasses.replace(
        with_ablations(TC, ["p2p", "mc"]),
        augment=False,
        lr=3e-3,
        warmup_steps=10,
        steps=300,
        weight_decay=0.0,
    )
    step = make_train_step(MC, cfg, compiler_options=FAST)
    s = create_train_state(MC, cfg, jax.random.key(1))
    first = None
    for i in range(cfg.steps):
        s, m = step(s, batch, jax.random.key(i))
        first = float(m["action"]) if first is None else first
    last = float(m["action"])
    assert first > 1.0
    assert last < 0.05 * first, (first, last)


def test_checkpoint_roundtrip_and_resume(tmp_path, step_fn, batch):
    get = lambda i: make_batch(100 + i)
    ck = str(tmp_path / "ck")
    seen = []
    s2, m2 = train(
        MC,
        TC,
        get,
        checkpoint_dir=ck,
        num_steps=2,
        train_step=step_fn,
        on_metrics=lambda i, m: seen.append((i, m["loss"])),
    )
    assert [i for i, _ in seen] == [0, 1]
    c = Checkpointer(ck, keep=TC.keep_checkpoints)
    assert c.latest_step() == 2
    restored, meta = c.restore(abstract_train_state(MC, TC))
    c.close()
    assert int(restored.step) == 2 and meta["metrics"]["loss"] == pytest.approx(m2["loss"])
    _leaves_close(restored.params, s2.params, rtol=0, atol=0)
    _leaves_close(restored.opt_state, s2.opt_state, rtol=0, atol=0)
    _leaves_close(restored.ema_params, s2.ema_params, rtol=0, atol=0)
    pol = Policy(MC, compiler_options=FAST)
    obs = {
        "agentview_rgb": batch["agentview_rgb"][0],
        "eye_in_hand_rgb": batch["eye_in_hand_rgb"][0],
        "proprio": batch["proprio"][0],
    }
    np.testing.assert_array_equal(
        pol.apply(restored.params, obs, "open the drawer"),
        pol.apply(s2.params, obs, "open the drawer"),
    )
    # An existing run is refused without resume ...
    with pytest.raises(FileExistsError, match="resume"):
        train(MC, TC, get, checkpoint_dir=ck, num_steps=3, train_step=step_fn)
    # ... and resume continues exactly as an uninterrupted run.
    resumed = []
    s4, m4 = train(
        MC,
        TC,
        get,
        checkpoint_dir=ck,
        num_steps=4,
        resume=True,
        train_step=step_fn,
        on_metrics=lambda i, m: resumed.append((i, m["loss"])),
    )
    straight = []
    s4b, _ = train(
        MC,
        TC,
        get,
        num_steps=4,
        train_step=step_fn,
        on_metrics=lambda i, m: straight.append((i, m["loss"])),
    )
    assert [i for i, _ in resumed] == [2, 3]
    assert seen + resumed == straight
    _leaves_close(s4.params, s4b.params, rtol=0, atol=0)
    c = Checkpointer(ck, keep=TC.keep_checkpoints)
    assert c.all_steps()[-1] == 4 and len(c.all_steps()) <= TC.keep_checkpoints
    c.close()


def test_nan_loss_stops_with_step_and_term(tmp_path, step_fn):
    def get(i):
        b = make_batch(200 + i)
        if i == 3:
            b["proprio"] = np.full_like(b["proprio"], np.nan)
        return b

    ck = str(tmp_path / "nan")
    cfg = dataclasses.replace(TC, save_every=2)
    with pytest.raises(NonFiniteLossError, match=r"non-finite action = nan at step 3.*step 2") as e:
        train(MC, cfg, get, checkpoint_dir=ck, num_steps=10, train_step=step_fn)
    assert e.value.step == 3 and e.value.term == "action"
    c = Checkpointer(ck)
    assert c.latest_step() == 2
    c.close()


# ---- data parallel -------------------------------------------------------------------------------

_SHARD_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    sys.path.insert(0, {tests!r})
    from test_training import make_batch, MC, TC, FAST
    from leevla_jax.training import (create_train_state, make_train_step, make_mesh,
                                     shard_batch, replicate, shard_train_step)
    assert jax.device_count() == 4, jax.devices()
    state = create_train_state(MC, TC, jax.random.key(0))
    mesh = make_mesh()
    sharded = shard_train_step(make_train_step(MC, TC, jit=False), mesh, FAST)
    sb = shard_batch(make_batch(7), mesh)
    assert len(sb["actions"].sharding.device_set) == 4
    s2, m2 = sharded(replicate(state, mesh), sb, jax.random.key(9))
    leaves = jax.tree_util.tree_leaves(s2.params)
    np.savez({out!r}, *[np.asarray(x) for x in leaves])
    print(json.dumps({{k: float(v) for k, v in m2.items()}}))
""")


def test_sharded_step_equals_single_device(tmp_path, state0, step_fn):
    """4 forced host devices in a subprocess (the flag must precede JAX's start) vs the
    single-device step of this process on the same state, batch and key."""
    s1, m1 = step_fn(state0, make_batch(7), jax.random.key(9))
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4"
    ).strip()
    npz = str(tmp_path / "sharded_params.npz")
    script = _SHARD_SCRIPT.format(tests=os.path.join(REPO, "tests"), out=npz)
    out = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    m2 = json.loads(out.stdout.strip().splitlines()[-1])
    # The clustering-dependent terms get 1e-3: the devices' partial matmuls round differently,
    # which on some CPUs (Intel AVX-512 here; AMD agreed to 1e-4) moves P2P by ~2e-4 relative.
    loose = {"p2p", "mc", "loss"}
    for k, v in m1.items():
        rel = 1e-3 if k in loose else 1e-4
        assert m2[k] == pytest.approx(float(v), rel=rel, abs=1e-6), (k, m2[k], float(v))
    with np.load(npz) as z:
        leaves2 = [z[f"arr_{i}"] for i in range(len(z.files))]
    leaves1 = jax.tree_util.tree_leaves(s1.params)
    assert len(leaves1) == len(leaves2)
    diff = max(float(np.abs(np.asarray(a) - b).max()) for a, b in zip(leaves1, leaves2))
    assert diff < 1e-5


def test_budget_plan_steps():
    """training/budget.py: the steps that fit = probe + floor(time left / median step), with the
    first probe step's excess over the median as the continuation's compile; the deadline is the
    budget less the evaluation's floor."""
    from leevla_jax.training.budget import BudgetError, plan_steps

    probe = [30.0, 0.5, 0.4, 0.6, 0.5]  # compile + step, then steps: median 0.5, compile 29.5
    plan = plan_steps(2700.0, 900.0, 480.0, probe)
    # 2700 - 900 - 480 - 29.5 = 1290.5 s left -> 2581 steps of 0.5 s, after the 5 probe steps
    assert (plan.steps, plan.step_s, plan.compile_s, plan.probe_steps) == (2586, 0.5, 29.5, 5)
    assert plan.to_json()["steps"] == 2586 and plan.to_json()["elapsed_s"] == 900.0
    assert plan.deadline_s == 2700.0  # no evaluation floor: the whole budget
    assert plan_steps(2700.0, 900.0, 480.0, probe, 240.0).deadline_s == 2460.0
    with pytest.raises(ValueError, match="eval_floor_s 500.0 must be in"):
        plan_steps(2700.0, 900.0, 480.0, probe, 500.0)
    assert plan_steps(100.0, 10.0, 0.0, [1.0, 2.0]).steps == 2 + 45  # compile 0: floor(90 / 2)
    with pytest.raises(BudgetError, match="no time to train past the 5-step probe"):
        plan_steps(2700.0, 2200.0, 480.0, probe)
    with pytest.raises(ValueError, match=">= 2 probe step times"):
        plan_steps(2700.0, 0.0, 0.0, [1.0])


def test_budget_deadline_stretches_with_the_pace():
    """BudgetPlan.stops: at the probe's pace (or faster) training stops at deadline_s; when the
    recent steps take r times the probe's, the evaluation's floor is r times longer."""
    from leevla_jax.training.budget import plan_steps, recent_step_s

    plan = plan_steps(2700.0, 300.0, 480.0, [30.0, 0.2, 0.2], 240.0)  # deadline 2460 s
    assert not plan.stops(2459.0, 0.2) and plan.stops(2460.0, 0.2)
    assert not plan.stops(2459.0, 0.1) and plan.stops(2460.0, 0.1)  # faster: no later
    # 1.5x the probe's step: floor 360 s -> stops at 2340 s
    assert not plan.stops(2339.0, 0.3) and plan.stops(2340.0, 0.3)
    clock = [0.0, 10.0, 10.2, 10.5, 10.6]  # steps of 10, 0.2, 0.3, 0.1 s
    assert recent_step_s(clock) == pytest.approx(0.25)  # median of the four
    assert recent_step_s(clock, n=3) == pytest.approx(0.2)  # the last three


def test_stop_on_signals_sets_the_request_then_restores_handlers():
    """The first SIGTERM / SIGINT only sets the request (the loop's should_stop), a second SIGINT
    raises KeyboardInterrupt, and the previous handlers are back outside; disabled, the request
    stays unset and no handler is installed."""
    import signal

    from leevla_jax.training.preemption import stop_on_signals

    before = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT)}
    with stop_on_signals() as stop:
        assert not stop(0)
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop(3) and stop.signum == signal.SIGTERM and stop.name == "SIGTERM"
        os.kill(os.getpid(), signal.SIGTERM)  # a repeated SIGTERM keeps the first request
        assert stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert {s: signal.getsignal(s) for s in before} == before
    with stop_on_signals(enabled=False) as stop:
        assert {s: signal.getsignal(s) for s in before} == before and not stop(0)
