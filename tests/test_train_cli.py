"""`train.py` end to end at `tiny` scale on one task: collect → train → checkpoint → reload →
same actions; an existing --out is refused without --resume; --resume continues the run."""

import dataclasses
import json
import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import train  # noqa: E402

TASK = "open_the_drawer"
# The --steps of every run here (the fixture's, the resumed copy, the killed run, its resumption
# and the uninterrupted reference): the step count is in the compiled train step (the LR
# schedule), so one count lets these runs share one compile (tests/conftest.py's cache).
LONG_STEPS = 12
SAVE_EVERY = 4  # checkpoints at steps 4, 8, 12 (keep_checkpoints 3 keeps them all)


def run_train(out, data, steps, *extra):
    return train.main(
        [
            "--scale",
            "tiny",
            "--tasks",
            TASK,
            "--demos",
            "1",
            "--steps",
            str(steps),
            "--eval-episodes",
            "0",
            "--out",
            str(out),
            "--data",
            str(data),
            "--no-progress",
            *extra,
        ]
    )


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    out, data = root / "run", root / "data"
    with pytest.MonkeyPatch.context() as mp:
        # One demo takes at most 4 attempts (envs/collect.py's max_attempts_factor): 8 vmapped
        # slots start them all at once as train.py's 64 do, at an eighth of the physics per step,
        # and a demo does not depend on the slot or batch it ran in (envs/collect.py).
        mp.setattr(train, "COLLECT_BATCH", 8)
        assert run_train(out, data, LONG_STEPS, "--save-every", str(SAVE_EVERY)) == 0
    return out, data


def test_run_folder_contents(tiny_run):
    out, _ = tiny_run
    for name in ("config.json", "norm_stats.json", "metrics.jsonl", "checkpoints", "tensorboard"):
        assert (out / name).exists(), name
    config = json.loads((out / "config.json").read_text())
    assert config["scale"] == "tiny" and config["train"]["steps"] == LONG_STEPS
    steps = [json.loads(l)["step"] for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == list(range(LONG_STEPS))
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["12", "4", "8"]


def test_reload_gives_same_actions(tiny_run):
    from leevla_jax.evaluation.trained_run import load_run

    out, _ = tiny_run
    a, b = load_run(str(out)), load_run(str(out))
    assert a.step == LONG_STEPS
    policy = a.policy()
    s = a.model_cfg.image_size
    obs = {
        "agentview_rgb": np.full((s, s, 3), 90, np.uint8),
        "eye_in_hand_rgb": np.full((s, s, 3), 30, np.uint8),
        "proprio": np.linspace(-1, 1, 8).astype(np.float32),
    }
    act_a = np.asarray(policy.apply(a.params, obs, "open the drawer of the cabinet"))
    act_b = np.asarray(policy.apply(b.params, obs, "open the drawer of the cabinet"))
    assert act_a.shape == (a.model_cfg.chunk, 7) and np.all(np.isfinite(act_a))
    np.testing.assert_array_equal(act_a, act_b)


def test_load_run_by_step(tiny_run):
    from leevla_jax.evaluation.trained_run import load_run
    from leevla_jax.training.run_dir import RunDirError

    out, _ = tiny_run
    assert load_run(str(out), 4).step == 4
    with pytest.raises(RunDirError, match=r"no checkpoint of step 3; have \[4, 8, 12\]"):
        load_run(str(out), 3)
    # No policy EMA kept (train.policy_ema 0): auto and online give the online params.
    assert load_run(str(out)).weights == load_run(str(out), weights="online").weights == "online"
    with pytest.raises(RunDirError, match="kept no policy EMA"):
        load_run(str(out), weights="ema")


def test_existing_out_refused_then_resumed(tiny_run, tmp_path, capsys):
    """An existing --out is refused without --resume. A copy of the run as a stop after its
    step-4 checkpoint leaves it (checkpoints 8 and 12 gone, two rows logged past step 4) resumes
    with nothing but `--resume RUN` to the fixture's final parameters and metrics, bit for bit,
    the rows past the checkpoint dropped and logged again (the SIGKILL version below runs with
    LEEVLA_SLOW_TESTS=1)."""
    import shutil

    out, data = tiny_run
    assert run_train(out, data, LONG_STEPS) == 2
    assert "--resume" in capsys.readouterr().err
    cut = tmp_path / "stopped"
    shutil.copytree(out, cut)
    for step in ("8", "12"):
        shutil.rmtree(cut / "checkpoints" / step)
    rows = (out / "metrics.jsonl").read_text().splitlines(keepends=True)
    (cut / "metrics.jsonl").write_text("".join(rows[: SAVE_EVERY + 2]))
    assert train.main(["--resume", str(cut), "--no-progress"]) == 0  # data cached: no collection
    assert _metric_rows(cut) == _metric_rows(out)
    _assert_same_final_params(cut, out, LONG_STEPS)


def test_sigterm_checkpoints_the_step_then_resume_equals_uninterrupted(
    tiny_run, tmp_path, monkeypatch, capsys
):
    """SIGTERM mid-run (sent after the 6th step, between checkpoints 4 and 8) ends train.py with
    143 and a checkpoint at step 6, the rows logged up to it; `--resume RUN` then finishes the
    schedule bitwise at the fixture's parameters and metrics, every step logged once."""
    import signal

    from leevla_jax.training import loop

    _, data = tiny_run
    check_finite = loop.check_finite

    def check_then_signal(metrics, step, last_saved):
        check_finite(metrics, step, last_saved)
        if step == 5:
            os.kill(os.getpid(), signal.SIGTERM)

    out, handler = tmp_path / "stopped", signal.getsignal(signal.SIGTERM)
    with monkeypatch.context() as mp:
        mp.setattr(loop, "check_finite", check_then_signal)
        code = run_train(out, data, LONG_STEPS, "--save-every", str(SAVE_EVERY))
    assert code == 128 + signal.SIGTERM
    err = capsys.readouterr().err
    assert f"stopped by SIGTERM after step 6 of {LONG_STEPS}" in err and "--resume" in err
    assert sorted(d for d in os.listdir(out / "checkpoints") if d.isdigit()) == ["4", "6"]
    assert [r["step"] for r in _metric_rows(out)][-1] <= 5
    assert signal.getsignal(signal.SIGTERM) is handler  # train.py's handler is gone again
    assert train.main(["--resume", str(out), "--no-progress"]) == 0
    assert _metric_rows(out) == _metric_rows(tiny_run[0])
    _assert_same_final_params(out, tiny_run[0], LONG_STEPS)


def _assert_same_final_params(out_a, out_b, steps):
    """Both runs' latest checkpoints are step `steps` with bitwise equal parameters."""
    import jax

    (step_a, params_a), (step_b, params_b) = _final_params(out_a), _final_params(out_b)
    assert step_a == step_b == steps
    for a, b in zip(jax.tree_util.tree_leaves(params_a), jax.tree_util.tree_leaves(params_b)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _final_params(out):
    from leevla_jax.evaluation.trained_run import load_run

    run = load_run(str(out))
    return run.step, run.params


def _metric_rows(out):
    return [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="a train.py subprocess and two more 12-step runs (~1 min); set LEEVLA_SLOW_TESTS=1",
)
def test_sigkill_then_resume_equals_uninterrupted(tiny_run, tmp_path):
    """Kill train.py with SIGKILL mid-training, resume with nothing but `--resume RUN`: the
    config comes from RUN/config.json (not from the flags' defaults), the final parameters are
    bitwise those of an uninterrupted run, metrics.jsonl holds every step exactly once (the
    rows the killed run logged after its last checkpoint are dropped, then logged again) with
    the uninterrupted run's values, and config.json is not rewritten."""
    import signal
    import subprocess
    import time

    _, data = tiny_run
    out = tmp_path / "killed"
    steps, kill_at = LONG_STEPS, 6  # killed past its step-4 checkpoint: rows after it to drop
    flags = [
        "--scale",
        "tiny",
        "--tasks",
        TASK,
        "--demos",
        "1",
        "--steps",
        str(steps),
        "--save-every",
        "4",
        "--eval-episodes",
        "0",
        "--data",
        str(data),
        "--no-progress",
    ]
    # train.py with each logged step slowed to 0.5 s (patched here, in the child), so that the
    # kill lands mid-run however fast the machine is (>= 3 s left when kill_at rows exist).
    slow = (
        "import sys, time; sys.path.insert(0, sys.argv[1]); import train; "
        "from leevla_jax.training import run_dir; log = run_dir.MetricsLog.log; "
        "run_dir.MetricsLog.log = lambda self, *a: (log(self, *a), time.sleep(0.5)); "
        "sys.exit(train.main(sys.argv[2:]))"
    )
    cmd = [
        sys.executable,
        "-c",
        slow,
        os.path.dirname(os.path.abspath(train.__file__)),
        *flags,
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = out / "metrics.jsonl"
    deadline = time.time() + 600
    try:
        while time.time() < deadline and proc.poll() is None:
            if metrics.exists() and len(metrics.read_text().splitlines()) >= kill_at:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "train.py ended before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed_rows = len(metrics.read_text().splitlines())
    assert kill_at <= killed_rows < steps
    config = (out / "config.json").read_bytes()
    assert train.main(["--resume", str(out)]) == 0
    assert (out / "config.json").read_bytes() == config

    ref = tmp_path / "uninterrupted"
    assert train.main([*flags, "--out", str(ref)]) == 0
    _assert_same_final_params(out, ref, steps)
    rows, ref_rows = _metric_rows(out), _metric_rows(ref)
    assert [r["step"] for r in rows] == list(range(steps))
    assert rows == ref_rows


def test_resume_refuses_contradicting_flags(tiny_run, capsys):
    """A flag that contradicts config.json is refused naming the field, before anything is
    collected or compiled and without touching the run folder; --steps is accepted."""
    out, data = tiny_run
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    for flags, culprit in (
        (["--seed", "3"], "--train.seed 3 contradicts train.seed = 0"),
        (["--batch-size", "8"], "train.batch_size = 4"),
        (["--scale", "mini"], "--scale 'mini' contradicts scale = 'tiny'"),
        (["--no-mc"], "train.aux.use_mc = True"),
        (["--demos", "3"], "data.demos_per_task = 1"),
    ):
        assert train.main(["--resume", str(out), *flags]) == 2
        err = capsys.readouterr().err
        assert culprit in err and len(err.strip().splitlines()) == 1, err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_truncate_metrics_keeps_steps_before_the_checkpoint(tmp_path):
    from leevla_jax.training import run_dir

    rows = [json.dumps({"step": s, "loss": 0.5 + s}) for s in range(8)]
    (tmp_path / "metrics.jsonl").write_text("\n".join(rows) + "\n" + '{"step": 8, "lo')
    assert run_dir.truncate_metrics(str(tmp_path), 5) == 5
    assert (tmp_path / "metrics.jsonl").read_text() == "\n".join(rows[:5]) + "\n"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]  # no temp file left


def test_heldout_l1_matches_a_per_frame_loop(tiny_run, tmp_path, capsys):
    """evaluation.heldout (batched, padded) = a loop of one-observation policy calls with the
    chunk target and mask built by hand from the demo's normalized actions."""
    import glob

    from leevla_jax.data import LiberoDataset, LoaderConfig
    from leevla_jax.evaluation import heldout
    from leevla_jax.evaluation.trained_run import load_run

    out, data = tiny_run
    (task_file,) = glob.glob(str(data / "**" / "*.hdf5"), recursive=True)
    path = tmp_path / "heldout.json"
    assert heldout.main(["--checkpoint", str(out), "--data", task_file, "--out", str(path)]) == 0
    result = json.loads(path.read_text())

    run = load_run(str(out))
    policy = run.policy()
    chunk = run.model_cfg.chunk
    ds = LiberoDataset(
        task_file,
        LoaderConfig(chunk=chunk, image_size=run.model_cfg.image_size),
        stats=run.stats,
    )
    instruction = ds.instructions[0]
    errors = []  # per frame: f64[F], the mean over its valid chunk steps of |pred - target|
    for i in range(ds.num_frames):
        d = ds.frame_demo[i]
        start, length, t = ds.demo_start[d], ds.demo_len[d], ds.frame_t[i]
        frame = ds.get_batch(np.array([i]))
        obs = {k: frame[k][0] for k in ("agentview_rgb", "eye_in_hand_rgb", "proprio")}
        pred = np.asarray(policy.apply(run.params, obs, instruction))
        per_step = [
            np.abs(pred[j] - ds.actions[start + min(t + j, length - 1)]) for j in range(chunk)
        ]
        valid = [t + j < length for j in range(chunk)]
        errors.append(sum(e for e, v in zip(per_step, valid) if v) / sum(valid))
    per_dim = np.mean(errors, axis=0)
    errors = [e.sum() for e in errors]
    assert result["frames"] == ds.num_frames and result["step"] == run.step
    np.testing.assert_allclose(result["l1"], np.mean(errors), rtol=1e-5)
    np.testing.assert_allclose(result["l1_per_dim"], per_dim, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(result["tasks"][instruction]["l1"], np.mean(errors), rtol=1e-5)

    assert heldout.main(["--checkpoint", str(tmp_path / "nope"), "--data", task_file]) == 2
    assert "nope" in capsys.readouterr().err


@pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="compiles the goal rollout in 2 worker processes and again here; set LEEVLA_SLOW_TESTS=1",
)
def test_eval_workers_equal_their_parts_in_process(tiny_run, tmp_path):
    """eval.py --workers 2 on a trained run: worker w's episodes (e % 2 == w) give the outcomes
    its shard gives in this process (same batch shape, so bitwise: success, steps, final state),
    merged into one table, with every filmed episode's video moved into the folder."""
    from leevla_jax.evaluation import evaluator, workers
    from leevla_jax.evaluation.protocol import EvalProtocol
    from leevla_jax.evaluation.trained_run import load_run

    run = load_run(str(tiny_run[0]))
    size = run.model_cfg.image_size
    tasks = ["open_the_drawer", "press_the_button", "put_the_bowl_on_the_plate"]
    proto = EvalProtocol(episodes=3, seeds=(0,))
    merged = workers.evaluate_suite_in_workers(
        run.path,
        run.step,
        run.weights,
        "goal",
        tasks,
        proto,
        2,
        out_dir=str(tmp_path),
        videos_per_task=2,
    )
    assert merged.tasks == tasks
    envs_list = evaluator.make_suite_envs("goal", size, tasks)
    for w in range(2):
        ref = evaluator.evaluate_suite(
            "goal",
            run.controller_factory(),
            proto,
            image_size=size,
            progress=False,
            envs_list=envs_list,
            shard=(w, 2),
        )
        eps = evaluator.shard_episodes(3, (w, 2))
        for field in ("success", "success_step", "diverged", "final_qpos"):
            np.testing.assert_array_equal(
                getattr(merged, field)[:, :, eps], getattr(ref, field)[:, :, eps], err_msg=field
            )
    want = sorted(f"{t}_{e}.mp4" for t in tasks for e in range(2))
    assert sorted(os.listdir(tmp_path / "videos" / "goal")) == want
    assert not [n for n in os.listdir(tmp_path) if n.startswith(".eval_workers_")]


def test_budgeted_run_equals_a_run_of_its_steps(tiny_run, tmp_path, monkeypatch):
    """A time-budgeted run (--budget-min: the warm-up probe, the plan, the continuation from the
    probe's checkpoint) that reaches its deadline stops there with its checkpoint, config.json
    records the planned steps, the plan and the step it stopped at, and `--resume` finishes the
    schedule bitwise where a plain run of the planned steps ends, every step logged once. The
    planner is fixed at the fixture's step count and a deadline of 0 s here, so training stops
    after the first step past the probe (its arithmetic: tests/test_training.py)."""

    from leevla_jax.training import budget

    _, data = tiny_run
    real = budget.plan_steps
    monkeypatch.setattr(
        budget,
        "plan_steps",
        lambda *a: dataclasses.replace(real(1e6, 0.0, 0.0, a[3]), steps=LONG_STEPS, deadline_s=0.0),
    )
    out = tmp_path / "budgeted"
    flags = ["--scale", "tiny", "--tasks", TASK, "--demos", "1", "--eval-episodes", "0"]
    flags += ["--budget-min", "30", "--save-every", str(SAVE_EVERY)]  # probe: 2 warm-up steps
    assert train.main([*flags, "--out", str(out), "--data", str(data), "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["train"]["steps"] == LONG_STEPS and config["budget"]["minutes"] == 30
    assert config["budget_plan"]["probe_steps"] == 2
    assert config["budget_plan"]["stopped_at_step"] == 3 == _final_params(out)[0]
    assert train.main(["--resume", str(out), "--no-progress"]) == 0
    _assert_same_final_params(out, tiny_run[0], LONG_STEPS)
    assert _metric_rows(out) == _metric_rows(tiny_run[0])


@pytest.mark.parametrize("progress", [True, False])
def test_collection_command_follows_no_progress(progress, tmp_path, monkeypatch):
    """train.py --no-progress reaches the collector (its bars would fill a log file); a
    collection that writes no summary is a PhaseError naming its exit code."""
    from leevla_jax.config import run_preset

    commands = []
    monkeypatch.setattr(train, "run_mjx_subprocess", lambda cmd: commands.append(cmd) or 7)
    run = run_preset("tiny")
    run = dataclasses.replace(run, data=dataclasses.replace(run.data, root=str(tmp_path)))
    with pytest.raises(train.PhaseError, match="exit code 7"):
        train.collect_data(run, 16, progress=progress)
    (cmd,) = commands
    assert cmd[:2] == ["-m", "leevla_jax.data.collect"]
    assert ("--no-progress" in cmd) is (not progress)
