"""`train.py` end to end at `tiny` scale on one task: collect → train → checkpoint → reload →
same actions; an existing --out is refused without --resume; --resume continues the run."""

import json
import os
import sys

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


def test_load_run_by_step(tiny_run):
    from leevla_jax.evaluation.checkpoint import load_run
    from leevla_jax.training.run_dir import RunDirError
    out, _ = tiny_run
    assert load_run(str(out), 4).step == 4
    with pytest.raises(RunDirError, match=r"no checkpoint of step 3; have \[.*4\]"):
        load_run(str(out), 3)


def test_existing_out_refused_then_resumed(tiny_run, capsys):
    out, data = tiny_run
    assert run_train(out, data, 6) == 2
    assert "--resume" in capsys.readouterr().err
    assert run_train(out, data, 6, "--resume") == 0  # data cached: no collection this time
    lines = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert [l["step"] for l in lines] == [0, 1, 2, 3, 4, 5]
    assert all(np.isfinite(l["loss"]) for l in lines)


def test_sigkill_then_resume_continues(tiny_run, tmp_path):
    """Kill train.py with SIGKILL mid-training, resume: steps continue from the last complete
    checkpoint, whose first step reproduces the killed run's loss of that step exactly (later
    steps differ slightly: a shorter --steps changes the cosine learning-rate schedule)."""
    import signal
    import subprocess
    import time
    _, data = tiny_run
    out = tmp_path / "killed"
    cmd = [sys.executable, os.path.join(os.path.dirname(train.__file__), "train.py"), "--scale",
           "tiny", "--tasks", TASK, "--demos", "1", "--steps", "400", "--save-every", "4",
           "--eval-episodes", "0", "--out", str(out), "--data", str(data), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = out / "metrics.jsonl"
    deadline = time.time() + 300
    try:
        while time.time() < deadline and proc.poll() is None:
            if metrics.exists() and len(metrics.read_text().splitlines()) >= 10:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "train.py ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = {}
    for line in metrics.read_text().splitlines():
        row = json.loads(line)
        before[row["step"]] = row["loss"]
    assert len(before) >= 10
    from leevla_jax.training.checkpoint import Checkpointer
    ckpt = Checkpointer(str(out / "checkpoints"))
    last = ckpt.latest_step()
    ckpt.close()
    assert last is not None and last % 4 == 0 and last <= max(before) + 1
    assert train.main(cmd[2:cmd.index("--steps") + 1] + [str(last + 3)]
                      + cmd[cmd.index("--steps") + 2:] + ["--resume"]) == 0
    rows = [json.loads(l) for l in metrics.read_text().splitlines()]
    resumed = rows[len(before):]
    assert [r["step"] for r in resumed] == [last, last + 1, last + 2]
    if last in before:  # the killed run had taken this step after saving: same loss
        assert resumed[0]["loss"] == before[last]
    assert all(np.isfinite(r["loss"]) for r in resumed)


def test_heldout_l1_matches_a_per_frame_loop(tiny_run, tmp_path, capsys):
    """evaluation.heldout (batched, padded) = a loop of one-observation policy calls with the
    chunk target and mask built by hand from the demo's normalized actions."""
    import glob

    from leevla_jax.data import LiberoDataset, LoaderConfig
    from leevla_jax.evaluation import heldout
    from leevla_jax.evaluation.checkpoint import load_run
    out, data = tiny_run
    (task_file,) = glob.glob(str(data / "**" / "*.hdf5"), recursive=True)
    path = tmp_path / "heldout.json"
    assert heldout.main(["--checkpoint", str(out), "--data", task_file, "--out", str(path)]) == 0
    result = json.loads(path.read_text())

    run = load_run(str(out))
    policy = run.policy()
    chunk = run.model_cfg.chunk
    ds = LiberoDataset(task_file, LoaderConfig(chunk=chunk, image_size=run.model_cfg.image_size,
                                               prefetch=0), stats=run.stats)
    instruction = ds.instructions[0]
    errors = []
    for i in range(ds.num_frames):
        d = ds.frame_demo[i]
        start, length, t = ds.demo_start[d], ds.demo_len[d], ds.frame_t[i]
        frame = ds.get_batch(np.array([i]))
        obs = {k: frame[k][0] for k in ("agentview_rgb", "eye_in_hand_rgb", "proprio")}
        pred = np.asarray(policy.apply(run.params, obs, instruction))
        per_step = [np.abs(pred[j] - ds.actions[start + min(t + j, length - 1)]).sum()
                    for j in range(chunk)]
        valid = [t + j < length for j in range(chunk)]
        errors.append(sum(e for e, v in zip(per_step, valid) if v) / sum(valid))
    assert result["frames"] == ds.num_frames and result["step"] == run.step
    np.testing.assert_allclose(result["l1"], np.mean(errors), rtol=1e-5)
    np.testing.assert_allclose(result["tasks"][instruction]["l1"], np.mean(errors), rtol=1e-5)

    assert heldout.main(["--checkpoint", str(tmp_path / "nope"), "--data", task_file]) == 2
    assert "nope" in capsys.readouterr().err
