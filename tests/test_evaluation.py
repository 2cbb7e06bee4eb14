"""The closed-loop evaluator: the scripted expert through the jitted evaluator, jitted vs
Python-loop outcomes, results files and videos. Small images and few episodes keep it fast."""

import json

import jax
import numpy as np
import pytest

from leevla_jax.evaluation import evaluator, protocol, report, rollout

IMAGE = 16


@pytest.fixture(scope="module")
def goal_envs():
    return evaluator.make_suite_envs("goal", IMAGE)


@pytest.fixture(scope="module")
def expert_outcome(goal_envs):
    proto = protocol.EvalProtocol(episodes=2, seeds=(0,), batch_size=20)
    return proto, evaluator.evaluate_suite("goal", rollout.expert_controller, proto,
                                           image_size=IMAGE, envs_list=goal_envs, progress=False)


def test_expert_scores_through_the_evaluator(expert_outcome):
    _, outcome = expert_outcome
    assert outcome.success.shape == (10, 1, 2)
    assert outcome.success.mean() >= 0.95, outcome.success[:, 0]
    steps = outcome.success_step[outcome.success]
    assert np.all(steps >= protocol.EvalProtocol().wait_steps)  # nothing moves while waiting
    assert not outcome.diverged.any()


def test_python_loop_matches_jitted(goal_envs, expert_outcome):
    proto, outcome = expert_outcome
    shortest = int(np.argmin([e.max_steps for e in goal_envs]))
    picks = [(shortest, 0, 1)]
    for (i, s, e), res in zip(picks, evaluator.evaluate_python_loop(
            goal_envs, rollout.expert_controller, proto, picks)):
        assert res["success"] == outcome.success[i, s, e]
        assert res["success_step"] == outcome.success_step[i, s, e]
        # vmapped and unbatched MJX (CG solver) round differently: resting objects end up to a
        # fraction of a millimetre apart, the same episode otherwise.
        np.testing.assert_allclose(res["final_qpos"], outcome.final_qpos[i, s, e], atol=2e-3)


def test_initial_states_fixed_per_seed():
    data = lambda task, seed, n: np.asarray(jax.random.key_data(
        protocol.initial_state_keys(task, seed, n)))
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
    batch = {"agentview_rgb": img(), "eye_in_hand_rgb": img(), "future_agentview_rgb": img(),
             "future_eye_in_hand_rgb": img(), "tokens": rng.integers(1, 200, (2, 8)).astype(np.int32),
             "token_mask": np.ones((2, 8), bool)}
    maps = diagnostics.patch_maps(cfg, tcfg, state.params, state.target_params, batch)
    n = 2 * cfg.vision.towers[0].num_patches
    assert all(maps[k].shape == (2, n) for k in diagnostics.MAPS)
    assert np.all((maps["beta"] >= 0.5) & (maps["beta"] < 1.0))
    paths = diagnostics.write_heatmaps(str(tmp_path), cfg, tcfg, state.params, state.target_params, batch)
    assert len(paths) == 2
    for path in paths:
        picture = cv2.imread(path)
        assert picture is not None and picture.std() > 1.0  # a real, non-constant picture
        assert picture.shape[1] == 6 * s * 4 and picture.shape[0] == 2 * s * 4
