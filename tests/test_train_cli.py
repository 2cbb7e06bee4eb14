"""`train.py` end to end at `tiny` scale on one task: collect → train → checkpoint → reload →
same actions; an existing --out is refused without --resume; --resume continues the run."""

import json
import os
import sys

import jax
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import train  # noqa: E402

TASK = "open_the_drawer"


def run_train(out, data, steps, *extra):
    return train.main(["--scale", "tiny", "--tasks", TASK, "--demos", "1", "--steps", str(steps),
                       "--eval-episodes", "0", "--out", str(out), "--data", str(data),
                       "--no-progress", *extra])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    out, data = root / "run", root / "data"
    assert run_train(out, data, 4) == 0
    return out, data


def test_run_folder_contents(tiny_run):
    out, _ = tiny_run
    for name in ("config.json", "norm_stats.json", "metrics.jsonl", "checkpoints", "tensorboard"):
        assert (out / name).exists(), name
    config = json.loads((out / "config.json").read_text())
    assert config["scale"] == "tiny" and config["train"]["steps"] == 4
    steps = [json.loads(l)["step"] for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [0, 1, 2, 3]


def test_reload_gives_same_actions(tiny_run):
    from leevla_jax.evaluation.checkpoint import load_run
    out, _ = tiny_run
    a, b = load_run(str(out)), load_run(str(out))
    assert a.step == 4
    policy = a.policy()
    s = a.model_cfg.image_size
    obs = {"agentview_rgb": np.full((s, s, 3), 90, np.uint8),
           "eye_in_hand_rgb": np.full((s, s, 3), 30, np.uint8),
           "proprio": np.linspace(-1, 1, 8).astype(np.float32)}
    act_a = np.asarray(policy.apply(a.params, obs, "open the drawer of the cabinet"))
    act_b = np.asarray(policy.apply(b.params, obs, "open the drawer of the cabinet"))
    assert act_a.shape == (a.model_cfg.chunk, 7) and np.all(np.isfinite(act_a))
    np.testing.assert_array_equal(act_a, act_b)


def test_existing_out_refused_then_resumed(tiny_run, capsys):
    out, data = tiny_run
    assert run_train(out, data, 6) == 2
    assert "--resume" in capsys.readouterr().err
    assert run_train(out, data, 6, "--resume") == 0  # data cached: no collection this time
    lines = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert [l["step"] for l in lines] == [0, 1, 2, 3, 4, 5]
    assert all(np.isfinite(l["loss"]) for l in lines)
