"""The closed-loop evaluator: the scripted expert through the jitted evaluator, jitted vs
Python-loop outcomes, results files and videos. Small images and few episodes keep it fast."""

import functools
import json
import os
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from leevla_jax.evaluation import evaluator, protocol, report, rollout

IMAGE = 16


@pytest.fixture(scope="module")
def goal_envs():
    return evaluator.make_suite_envs("goal", IMAGE)


@pytest.fixture(scope="module")
def expert_outcome(goal_envs):
    # 20 episodes through 10 recycled slots, the first 10 (one per task) filmed by the queue
    proto = protocol.EvalProtocol(episodes=2, seeds=(0,), batch_size=10)
    return proto, evaluator.evaluate_suite(
        "goal",
        rollout.expert_controller,
        proto,
        image_size=IMAGE,
        envs_list=goal_envs,
        progress=False,
        videos_per_task=1,
    )


def test_expert_scores_through_the_evaluator(expert_outcome):
    _, outcome = expert_outcome
    assert outcome.success.shape == (10, 1, 2)
    assert outcome.success.mean() >= 0.95, outcome.success[:, 0]
    steps = outcome.success_step[outcome.success]
    assert np.all(steps >= protocol.EvalProtocol().wait_steps)  # nothing moves while waiting
    assert not outcome.diverged.any()


def test_queue_order_and_videos(expert_outcome):
    """The video episodes go first in the queue when they fit in its slots, and the queue films
    each to its end: as many frames as the episode's steps, the robot moving."""
    proto, outcome = expert_outcome
    table, filmed = evaluator.episode_queue([3, 4], 2, 2, 1, 8)
    assert filmed == 2 and table[:2] == [(3, 0, 0), (4, 0, 0)]
    assert sorted(table) == [(i, s, e) for i in (3, 4) for s in range(2) for e in range(2)]
    assert evaluator.episode_queue([3, 4], 2, 2, 3, 2)[1] == 0  # 4 videos > 2 slots: not filmed
    assert sorted(outcome.videos) == sorted(outcome.tasks)
    for i, task in enumerate(outcome.tasks):
        (clip,) = outcome.videos[task]
        assert outcome.success[i, 0, 0]  # so the episode ended at its success step
        assert clip.shape == (outcome.success_step[i, 0, 0] + 1, IMAGE, IMAGE, 3), task
        assert clip.dtype == np.uint8 and np.abs(clip[-1].astype(int) - clip[0]).max() > 0


SLOW = pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="compiles other jitted rollouts (~1 min each on 2 cores); the slot "
    "and buffer logic is test_recycled_slots_match_batch_and_python_loop"
    " (toy env); set LEEVLA_SLOW_TESTS=1",
)


@SLOW
def test_python_loop_matches_jitted(goal_envs, expert_outcome):
    proto, outcome = expert_outcome
    # The quickest success among the episodes loaded into a freed slot (queue position >= slots).
    table, _ = evaluator.episode_queue(list(range(10)), 1, 2, 1, proto.batch_size)
    later = table[proto.batch_size :]
    picks = [min(later, key=lambda p: outcome.success_step[p] if outcome.success[p] else 10**6)]
    for (i, s, e), res in zip(
        picks, evaluator.evaluate_python_loop(goal_envs, rollout.expert_controller, proto, picks)
    ):
        assert res["success"] == outcome.success[i, s, e]
        assert res["success_step"] == outcome.success_step[i, s, e]
        # vmapped and unbatched MJX (Newton solver) round differently: at the success step (the
        # episode's end, mid-motion) joints are a few 1e-3 apart, the same episode otherwise.
        np.testing.assert_allclose(res["final_qpos"], outcome.final_qpos[i, s, e], atol=1e-2)


@functools.lru_cache(maxsize=None)  # one controller per env: its compiled act is reused
def chunked_expert(env, chunk: int = 3) -> rollout.Controller:
    """A toy chunked policy: the expert's action at the query state, repeated over a chunk of 3
    with the translation shrinking along the chunk (so overlapping chunks differ)."""
    expert = rollout.expert_controller(env)

    def act(task_params, state, tokens, token_mask, key):
        a = expert.act(task_params, state, tokens, token_mask, key)  # [B, 1, 7]
        decay = 1.0 - 0.2 * jnp.arange(chunk, dtype=jnp.float32)[None, :, None]
        return a * jnp.where(jnp.arange(7) < 3, decay, 1.0)

    return rollout.Controller(chunk, act, "chunked-expert")


@SLOW
def test_python_loop_matches_jitted_chunk_execution(goal_envs):
    """Chunk execution options (issue 17) on a chunk-3 toy policy, re-queried every 2 steps with
    ACT ensembling: both evaluators give the same episode. One case only (each compiles its own
    rollout): whole-chunk execution is the equality test above, every mode on the toy env is
    test_recycled_slots_match_batch_and_python_loop. One task, 3 episodes through 2 slots (the
    third in a recycled slot, loaded at a multiple of k = 2) keep it cheap."""
    replan_every, temporal_ensemble = 2, 0.1
    # Task 0: the env whose jitted reset/step the Python loop of the test above already compiled.
    suite_envs = [goal_envs[0]]
    proto = protocol.EvalProtocol(
        episodes=3,
        seeds=(0,),
        batch_size=2,
        replan_every=replan_every,
        temporal_ensemble=temporal_ensemble,
    )
    outcome = evaluator.evaluate_suite(
        "goal", chunked_expert, proto, image_size=IMAGE, envs_list=suite_envs, progress=False
    )
    (res,) = evaluator.evaluate_python_loop(suite_envs, chunked_expert, proto, [(0, 0, 2)])
    assert res["success"] == outcome.success[0, 0, 2]
    assert res["success_step"] == outcome.success_step[0, 0, 2]
    np.testing.assert_allclose(res["final_qpos"], outcome.final_qpos[0, 0, 2], atol=1e-2)
    assert outcome.success.all()  # the toy policy solves the task: success_step is meaningful


@SLOW
def test_recycled_slots_match_batches_and_python_loop_goal(goal_envs):
    """The expert on 3 goal tasks of different horizons (100, 120, 220 steps), 2 episodes each
    through 2 recycled slots: per episode the same outcome as fixed batches of rollout_batch
    (recycle=False) and as the Python loop."""
    suite_envs = [goal_envs[2], goal_envs[0], goal_envs[3]]
    proto = protocol.EvalProtocol(episodes=2, seeds=(0,), batch_size=2)
    run = lambda recycle: evaluator.evaluate_suite(
        "goal",
        rollout.expert_controller,
        proto,
        image_size=IMAGE,
        envs_list=suite_envs,
        progress=False,
        recycle=recycle,
    )
    queue, batches = run(True), run(False)
    np.testing.assert_array_equal(queue.success, batches.success)
    np.testing.assert_array_equal(queue.success_step, batches.success_step)
    np.testing.assert_array_equal(queue.diverged, batches.diverged)
    np.testing.assert_allclose(queue.final_qpos, batches.final_qpos, atol=1e-2)  # cf. below
    picks = [(i, 0, e) for i in range(3) for e in range(2)]
    for (i, s, e), res in zip(
        picks, evaluator.evaluate_python_loop(suite_envs, rollout.expert_controller, proto, picks)
    ):
        assert res["success"] == queue.success[i, s, e]
        assert res["success_step"] == queue.success_step[i, s, e]
        assert res["diverged"] == queue.diverged[i, s, e]
        np.testing.assert_allclose(res["final_qpos"], queue.final_qpos[i, s, e], atol=1e-2)
    assert queue.success.all()


def act_temporal_ensemble(chunks: dict, horizon: int, steps: int, m):
    """ACT's evaluation loop (Zhao et al. 2023): all_time_actions[query step, step]; at step s
    the populated rows (oldest first) are averaged with weights exp(-m * i), normalized."""
    table = np.full((steps, steps + horizon, 2, 7), np.nan)
    for q, c in chunks.items():  # c: [B, T, 7]
        table[q, q : q + horizon] = np.swapaxes(c, 0, 1)
    out = []
    for s in range(steps):
        col = table[:, s]
        acts = col[~np.isnan(col[:, 0, 0])]  # [n, B, 7], oldest first
        if m is None:
            out.append(acts[-1])
        else:
            w = np.exp(-m * np.arange(len(acts)))
            out.append((acts * (w / w.sum())[:, None, None]).sum(0))
    return np.stack(out)


def test_ensemble_buffer_matches_act_loop():
    """The scan's fixed ring buffer (ceil(T/k) chunks) and the Python loop's list both give ACT's
    weighted mean (or the newest chunk's action without ensembling) at every step."""
    rng = np.random.default_rng(0)
    T, steps = 5, 13
    for k in range(1, T + 1):
        chunks = {q: rng.normal(size=(2, T, 7)).astype(np.float32) for q in range(0, steps, k)}
        for m in (None, 0.0, 0.1, 1.0):
            want = act_temporal_ensemble(chunks, T, steps, m)
            slots = rollout.buffer_slots(T, k, m)
            assert slots == (1 if m is None else -(-T // k))
            buffer = rollout.empty_buffer(2, slots, T)
            predictions = []
            for s in range(steps):
                if s % k == 0:
                    buffer = rollout.push_chunk(buffer, jnp.asarray(chunks[s]), s, k)
                    predictions.append((s, chunks[s]))
                np.testing.assert_allclose(
                    np.asarray(rollout.buffer_action(buffer, s, m)),
                    want[s],
                    rtol=1e-5,
                    atol=1e-6,
                    err_msg=f"{k=} {m=} {s=}",
                )
                if m is not None:  # the Python loop's list of covering predictions
                    covering = [c[:, s - q] for q, c in predictions if s - q < T]
                    for b in range(2):
                        got = rollout.ensemble_reference([a[b] for a in covering], m)
                        np.testing.assert_allclose(got, want[s, b], rtol=1e-5, atol=1e-6)
    # by hand: T = 3, k = 1, step 2 sees the chunks of steps 0, 1, 2 (oldest first)
    w = np.exp(-0.5 * np.arange(3))
    acts = [np.full(7, v, np.float32) for v in (1.0, 2.0, 4.0)]
    np.testing.assert_allclose(
        rollout.ensemble_reference(acts, 0.5),
        np.full(7, (w * [1, 2, 4]).sum() / w.sum()),
        rtol=1e-6,
    )


def test_chunk_execution_options_validated():
    assert protocol.EvalProtocol().query_interval(8) == 8  # LIBERO default: the whole chunk
    assert protocol.EvalProtocol(replan_every=3).query_interval(8) == 3
    assert protocol.EvalProtocol(temporal_ensemble=0.01).query_interval(8) == 1
    assert protocol.EvalProtocol(replan_every=4, temporal_ensemble=0.0).query_interval(8) == 4
    for bad in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="replan_every"):
            protocol.EvalProtocol(replan_every=bad)
    with pytest.raises(ValueError, match="replan_every"):
        protocol.EvalProtocol(replan_every=9).query_interval(8)
    for bad in (-0.1, float("nan"), float("inf"), "x"):
        with pytest.raises(ValueError, match="temporal_ensemble"):
            protocol.EvalProtocol(temporal_ensemble=bad)
    default = protocol.EvalProtocol().to_json(8)
    assert default["chunk_executed_whole"] and default["replan_every"] is None
    assert default["temporal_ensemble"] is None and default["query_interval"] == 8
    ens = protocol.EvalProtocol(replan_every=2, temporal_ensemble=0.1).to_json(8)
    assert (ens["replan_every"], ens["temporal_ensemble"], ens["query_interval"]) == (2, 0.1, 2)
    assert not ens["chunk_executed_whole"]
    assert protocol.EvalProtocol(replan_every=8).to_json(8)["chunk_executed_whole"]


def test_initial_states_fixed_per_seed():
    data = lambda task, seed, n: np.asarray(
        jax.random.key_data(protocol.initial_state_keys(task, seed, n))
    )
    a, b, c = data("t", 0, 3), data("t", 0, 5), data("t", 1, 3)
    np.testing.assert_array_equal(a, b[:3])  # episode i is the same whatever the count
    assert not np.array_equal(a, c)
    assert len({tuple(k) for k in b}) == 5
    assert not np.array_equal(a, data("u", 0, 3))  # tasks get their own lists


def test_results_json_and_markdown(tmp_path, expert_outcome):
    proto, outcome = expert_outcome
    results = report.results_json([outcome], proto.to_json())
    report.write_results(str(tmp_path), results, "expert")
    loaded = json.loads((tmp_path / "results.json").read_text())
    goal = loaded["suites"]["goal"]
    assert set(goal) >= {"success", "std", "tasks"}
    assert len(goal["tasks"]) == 10
    for task in goal["tasks"].values():
        assert isinstance(task["instruction"], str) and 0.0 <= task["success"] <= 1.0
    assert goal["success"] == pytest.approx(outcome.success.mean())
    assert loaded["protocol"]["wait_steps"] == 10
    assert loaded["protocol"]["chunk_executed_whole"] and loaded["protocol"]["replan_every"] is None
    md = (tmp_path / "results.md").read_text()
    assert "| I1 |" in md and "I10" in md and "LEEVLA-mini (paper, LIBERO)" in md


def test_video_round_trip(tmp_path):
    import cv2

    frames = np.zeros((6, 16, 24, 3), np.uint8)
    frames[:, :, :12, 0] = 255  # left half red
    path = tmp_path / "v.mp4"
    report.write_video(str(path), frames)
    cap = cv2.VideoCapture(str(path))
    read = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        read.append(f)
    assert len(read) == 6 and read[0].shape == (16, 24, 3)
    assert read[0][8, 4, 2] > 200 and read[0][8, 20, 2] < 60  # BGR: red stays on the left
    with pytest.raises(ValueError, match="frames"):
        report.write_video(str(path), frames[0])


def test_heatmaps_are_written_and_not_constant(tmp_path):
    import cv2
    from leevla_jax.config import TRAIN_DEFAULTS, get_scale
    from leevla_jax.evaluation import diagnostics
    from leevla_jax.training.state import create_train_state

    cfg, tcfg = get_scale("tiny"), TRAIN_DEFAULTS["tiny"]
    state = create_train_state(cfg, tcfg, jax.random.key(0))
    rng = np.random.default_rng(0)
    s = cfg.image_size
    img = lambda: rng.integers(0, 255, (2, s, s, 3), dtype=np.uint8)
    batch = {
        "agentview_rgb": img(),
        "eye_in_hand_rgb": img(),
        "future_agentview_rgb": img(),
        "future_eye_in_hand_rgb": img(),
        "tokens": rng.integers(1, 200, (2, 8)).astype(np.int32),
        "token_mask": np.ones((2, 8), bool),
    }
    maps = diagnostics.patch_maps(cfg, tcfg, state.params, state.target_params, batch)
    n = 2 * cfg.vision.towers[0].num_patches
    assert all(maps[k].shape == (2, n) for k in diagnostics.MAPS)
    assert np.all((maps["beta"] >= 0.5) & (maps["beta"] < 1.0))
    paths = diagnostics.write_heatmaps(
        str(tmp_path), cfg, tcfg, state.params, state.target_params, batch
    )
    assert len(paths) == 2
    for path in paths:
        picture = cv2.imread(path)
        assert picture is not None and picture.std() > 1.0  # a real, non-constant picture
        assert picture.shape[1] == 6 * s * 4 and picture.shape[0] == 2 * s * 4


class ToyState(NamedTuple):
    data: Any
    info: dict
    reward: jax.Array


class ToyData(NamedTuple):
    qpos: jax.Array


class ToyEnv:
    """A point that moves by 0.1·action[:2] per step; success (latched) within 0.15 of the
    task's goal, divergence (latched) beyond |x| > the task's bound: the evaluator's slot logic
    without MJX, so it compiles in a second."""

    def reset_with(self, params, key):
        return ToyState(
            ToyData(jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0)),
            {"success": jnp.array(False), "diverged": jnp.array(False)},
            jnp.zeros((), jnp.float32),
        )

    def step_with(self, params, state, action):
        x = state.data.qpos + 0.1 * action[:2] + 0.01 * action[6]
        diverged = state.info["diverged"] | jnp.any(jnp.abs(x) > params["bound"])
        success = (state.info["success"] | (jnp.linalg.norm(x - params["goal"]) < 0.15)) & ~diverged
        return ToyState(
            ToyData(x), {"success": success, "diverged": diverged}, success.astype(jnp.float32)
        )

    def render(self, data, camera):
        """A 2x2 picture of the position (for the filmed queue)."""
        pixel = jnp.clip(jnp.concatenate([data.qpos, data.qpos[:1]]) * 40 + 128, 0, 255)
        return (jnp.broadcast_to(pixel.astype(jnp.uint8), (2, 2, 3)),)


TOY_CALLS = []  # one entry per controller call (a host callback in the toy controller)


@functools.lru_cache(maxsize=None)
def toy_controller(chunk: int = 3) -> rollout.Controller:
    """Steps towards the goal, shrinking along the chunk, plus noise from the episode's key (so
    the act keys must follow the episode, not the slot)."""

    def act(task_params, state, tokens, token_mask, keys):
        jax.debug.callback(lambda: TOY_CALLS.append(1))
        towards = task_params["goal"] - state.data.qpos  # [B, 2]
        decay = 1.0 - 0.2 * jnp.arange(chunk, dtype=jnp.float32)[None, :, None]
        noise = jax.vmap(lambda k: 0.3 * jax.random.normal(k, (chunk, 2)))(keys)
        xy = jnp.clip(towards[:, None] * decay * 3.0 + noise, -1, 1)  # [B, T, 2]
        rest = jnp.broadcast_to(jnp.asarray([0, 0, 0, 0, -1.0]), xy.shape[:2] + (5,))
        return jnp.concatenate([xy, rest], axis=-1)

    return rollout.Controller(chunk, act, "toy")


TOY_ENV = ToyEnv()


@pytest.mark.parametrize("replan_every,temporal_ensemble", [(None, None), (2, None), (2, 0.1)])
def test_recycled_slots_match_batch_and_python_loop(replan_every, temporal_ensemble):
    """5 episodes of 3 tasks (different limits; one diverges) through 2 recycled slots give,
    per episode, the same outcome as one rollout_batch over all 5 and as the Python loop, for
    each chunk execution mode; the controller runs once per k global steps (loading aligned)."""
    wait, controller = 2, toy_controller()
    k = protocol.query_interval(controller.chunk, replan_every, temporal_ensemble)
    goals = {
        "goal": jnp.asarray([[0.5, 0.5], [-1.5, 0.0], [4.0, 0.0]]),
        "bound": jnp.asarray([5.0, 5.0, 2.0]),
    }
    task = np.asarray([0, 1, 2, 0, 1])
    params = jax.tree_util.tree_map(lambda x: x[task], goals)
    limits = jnp.asarray([wait + (9, 30, 40)[i] for i in task], jnp.int32)
    keys = jax.random.split(jax.random.key(3), 5)
    tokens, mask = jnp.zeros((5, 4), jnp.int32), jnp.ones((5, 4), bool)
    opts = dict(wait_steps=wait, replan_every=replan_every, temporal_ensemble=temporal_ensemble)
    act_key = jax.random.key(17)
    TOY_CALLS.clear()
    queue = jax.device_get(
        rollout.rollout_queue(
            TOY_ENV, controller, params, keys, tokens, mask, limits, act_key, batch=2, **opts
        )
    )
    calls = len(TOY_CALLS)
    horizon = int(limits.max())
    batch = jax.device_get(
        rollout.rollout_batch(
            TOY_ENV,
            controller,
            params,
            keys,
            tokens,
            mask,
            limits,
            act_key,
            horizon=horizon,
            record=2,
            **opts,
        )
    )
    # the same queue filming its first 2 episodes: same outcomes, the batch's frames to each end
    filmed = jax.device_get(
        rollout.rollout_queue(
            TOY_ENV,
            controller,
            params,
            keys,
            tokens,
            mask,
            limits,
            act_key,
            batch=2,
            record=2,
            record_steps=horizon,
            **opts,
        )
    )
    for name in ("success", "success_step", "diverged", "final_qpos", "steps"):
        np.testing.assert_array_equal(filmed[name], queue[name], err_msg=name)
    assert filmed["frames"].shape == (horizon, 2, 2, 2, 3)
    for j in range(5):
        seen = []  # the observe hook: (t, action, qpos) after every step
        loop = rollout.rollout_python_loop(
            TOY_ENV,
            controller,
            jax.tree_util.tree_map(lambda x: x[j], params),
            keys[j],
            tokens[j],
            mask[j],
            int(limits[j]),
            act_key,
            observe=lambda t, a, s: seen.append((t, np.asarray(a), np.asarray(s.data.qpos))),
            **opts,
        )
        assert [t for t, _, _ in seen] == list(range(loop["steps"]))
        np.testing.assert_array_equal(seen[-1][2], loop["final_qpos"])
        for t, a, _ in seen[:wait]:  # the protocol's dummy actions, then the policy's
            np.testing.assert_array_equal(a, np.asarray(protocol.DUMMY_ACTION, np.float32))
        if j < 2:
            n = int(filmed["frame_count"][j])
            assert n == loop["steps"], (j, n, loop["steps"])
            np.testing.assert_array_equal(filmed["frames"][:n, j], batch["frames"][:n, j])
            assert not filmed["frames"][n:, j].any()
        for name, out in (("queue", queue), ("batch", batch)):
            assert bool(out["success"][j]) == loop["success"], (name, j)
            assert int(out["success_step"][j]) == loop["success_step"], (name, j)
            assert bool(out["diverged"][j]) == loop["diverged"], (name, j)
            np.testing.assert_allclose(
                out["final_qpos"][j],
                loop["final_qpos"],
                rtol=1e-6,
                atol=1e-6,
                err_msg=f"{name} {j}",
            )
    # the cases the test is about: early successes free slots, a limit, a divergence
    assert queue["success"].any() and not queue["success"].all() and queue["diverged"].any()
    steps = int(queue["steps"])
    assert steps < 3 * int(limits.max())  # less than 3 fixed batches of 2 to the longest limit
    assert calls <= -(-steps // k), (calls, steps, k)  # one controller call per k global steps


def test_buffer_rings_are_per_episode():
    """Two episodes whose policy steps differ (one started later, its ring cleared) read their
    own chunks: the same actions as two separate buffers."""
    T, k, m = 4, 2, 0.1
    rng = np.random.default_rng(1)
    chunks = rng.normal(size=(6, 2, T, 7)).astype(np.float32)
    n = rollout.buffer_slots(T, k, m)
    both = rollout.empty_buffer(2, n, T)
    alone = [rollout.empty_buffer(1, n, T) for _ in range(2)]
    steps = [np.arange(0, 12, k), np.arange(0, 12, k) - 4]  # episode 1 starts 4 steps later
    for q in range(6):
        s = jnp.asarray([steps[0][q], steps[1][q]])
        if q == 2:  # episode 1 (re)starts: forget what the slot held before
            both = rollout.clear_buffer(both, jnp.asarray([False, True]))
            alone[1] = rollout.empty_buffer(1, n, T)
        ok = s >= 0
        both = rollout.push_chunk(both, jnp.asarray(chunks[q]), s, k, ok)
        for b in range(2):
            if ok[b]:
                alone[b] = rollout.push_chunk(alone[b], jnp.asarray(chunks[q][b : b + 1]), s[b], k)
        for off in range(k):
            got = np.asarray(rollout.buffer_action(both, s + off, m))
            for b in range(2):
                if ok[b]:
                    want = np.asarray(rollout.buffer_action(alone[b], s[b] + off, m))[0]
                    np.testing.assert_allclose(got[b], want, rtol=1e-6, err_msg=f"{q=} {b=}")


def test_method_label_names_the_ablation():
    import types

    from leevla_jax.config import TRAIN_DEFAULTS, with_ablations
    from leevla_jax.evaluation.run_eval import method_label

    run = lambda tc, w="online": types.SimpleNamespace(
        train_cfg=tc, scale="mini", step=7, weights=w
    )
    tc = TRAIN_DEFAULTS["mini"]
    assert method_label(run(tc)) == "LEEVLA-JAX mini (step 7)"
    assert method_label(run(tc, "ema")) == "LEEVLA-JAX mini (step 7, policy EMA)"
    assert method_label(run(with_ablations(tc, ["mc"]))) == "LEEVLA-JAX mini (step 7) without MC"
    oft = with_ablations(tc, ["p2p", "mc", "dpp"])
    assert method_label(run(oft)).startswith("OFT baseline: LEEVLA-JAX mini (step 7) with")


def test_worker_outcomes_merge_to_the_suite_outcome(expert_outcome, goal_envs):
    """eval.py --workers: worker w of n evaluates the episodes e % n == w of every task and seed
    (its queue and videos), its outcome goes through its JSON file, and the merge gives back the
    one-process table; shards that disagree on the table are refused."""
    from leevla_jax.evaluation import workers

    proto, outcome = expert_outcome
    assert (
        evaluator.shard_episodes(5, (1, 2)) == [1, 3] and evaluator.shard_episodes(1, (1, 2)) == []
    )
    assert workers.shards(50, 2) == 2 and workers.shards(1, 2) == 1 and workers.shards(3, 8) == 3
    table, filmed = evaluator.episode_queue([3, 4], 2, 5, 3, 16, shard=(1, 2))
    assert sorted(table) == [(i, s, e) for i in (3, 4) for s in (0, 1) for e in (1, 3)]
    assert table[:filmed] == [(3, 0, 1), (4, 0, 1)]  # its videos: episodes 1 of the first 3
    n = 2

    def part(w):
        mask = np.arange(outcome.success.shape[2]) % n == w
        blank = lambda x, fill: np.where(mask.reshape((1, 1, -1) + (1,) * (x.ndim - 3)), x, fill)
        sub = evaluator.SuiteOutcome(
            outcome.suite,
            list(outcome.tasks),
            list(outcome.instructions),
            blank(outcome.success, False),
            blank(outcome.success_step, -1),
            blank(outcome.diverged, False),
            blank(outcome.final_qpos, 0.0).astype(np.float32),
            1.0,
        )
        return workers.outcome_from_json(json.loads(json.dumps(workers.outcome_to_json(sub))))

    merged = workers.merge_outcomes([part(w) for w in range(n)], 2.5)
    assert merged.tasks == outcome.tasks and merged.instructions == outcome.instructions
    for field in ("success", "success_step", "diverged", "final_qpos"):
        got, want = getattr(merged, field), getattr(outcome, field)
        assert got.dtype == want.dtype and np.array_equal(got, want), field
    assert merged.seconds == 2.5
    other = part(1)
    other.tasks = other.tasks[::-1]
    with pytest.raises(ValueError, match="shard 1 evaluated"):
        workers.merge_outcomes([part(0), other], 1.0)
