"""Every bad input of issue 18's table is one line on stderr naming the culprit, exit code 2, no
traceback, and it fails before anything is collected, compiled or written: the run folder and
the data cache stay as they were. Fast: tiny prepared files only (no collection, no compile)."""

import dataclasses
import errno
import json
import os
import re
import sys

import h5py
import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import eval as eval_cli  # noqa: E402
import train  # noqa: E402
from leevla_jax.cli import UsageError  # noqa: E402
from envs import tasks as env_tasks  # noqa: E402
from leevla_jax.config import DATA_DEFAULTS, run_config_from_json, run_config_to_json  # noqa: E402
from leevla_jax.data import LiberoDataset, LoaderConfig, collection, compute_stats, write_task_file  # noqa: E402
from leevla_jax.data import collect as collect_cli  # noqa: E402
from leevla_jax.data.libero_hdf5 import VALUE_RANGE_ATTR, DatasetError  # noqa: E402

TASK = "open_the_drawer"
SIZE = 16  # the tiny scale's image size


def task_demo(rng, length=12):
    return {
        "obs/agentview_rgb": rng.integers(0, 255, (length, SIZE, SIZE, 3), np.uint8),
        "obs/eye_in_hand_rgb": rng.integers(0, 255, (length, SIZE, SIZE, 3), np.uint8),
        "obs/ee_pos": rng.normal(size=(length, 3)),
        "obs/ee_ori": rng.normal(size=(length, 3)),
        "obs/gripper_states": rng.normal(size=(length, 2)),
        "obs/joint_states": rng.normal(size=(length, 6)),
        "actions": rng.uniform(-1, 1, (length, 7)),
    }


def write_cache(root, demos=2):
    """A cache collection would reuse: DATA/16px/goal/<task>_demo.hdf5 with the task's
    instruction and this code's collection version."""
    rng = np.random.default_rng(0)
    path = os.path.join(root, f"{SIZE}px", "goal", collection.task_file_name(TASK))
    write_task_file(
        path,
        [task_demo(rng) for _ in range(demos)],
        language_instruction=env_tasks.TASKS[TASK].instruction,
        env_name=TASK,
        env_args={"image_size": SIZE, "collection_version": collection.COLLECTION_VERSION},
        chunk_frames=4,
    )
    assert (
        collection.incomplete_reason(path, demos, SIZE, env_tasks.TASKS[TASK].instruction) is None
    )
    return path


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache")
    return str(root), write_cache(str(root))


def snapshot(folder):
    out = {}
    for d, _, names in os.walk(folder):
        for n in names:
            with open(os.path.join(d, n), "rb") as f:
                out[os.path.relpath(os.path.join(d, n), folder)] = f.read()
    return out


def make_run(folder, data_root, stats="ok"):
    """A run folder as train.py writes it, without training: config.json + norm_stats.json."""
    from leevla_jax.training import run_dir

    _, run = train.build_run(
        [
            "--scale",
            "tiny",
            "--tasks",
            TASK,
            "--demos",
            "2",
            "--data",
            data_root,
            "--eval-episodes",
            "0",
        ]
    )
    os.makedirs(folder)
    run_dir.save_json_config(
        folder, run_config_to_json(run, {"dir": [], "frames": 24, "max_tokens": 30})
    )
    rng = np.random.default_rng(1)
    text = json.dumps(compute_stats(rng.normal(size=(20, 7)), rng.normal(size=(20, 8))).to_json())
    with open(os.path.join(folder, "norm_stats.json"), "w") as f:
        f.write(text if stats == "ok" else text[: len(text) // 2])
    return folder


def one_line(capsys):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    return err


TINY = ["--scale", "tiny", "--tasks", TASK, "--demos", "2", "--eval-episodes", "0", "--no-progress"]

# (train.py flags, culprit in the message)
TRAIN_ROWS = {
    "steps_0": (["--steps", "0"], "--steps 0: must be >= 1"),
    "steps_neg": (["--steps", "-5"], "--steps -5: must be >= 1"),
    "save_every_0": (["--save-every", "0"], "--save-every 0: must be >= 1"),
    "batch_size_0": (["--batch-size", "0"], "--batch-size 0: must be >= 1"),
    "demos_0": (["--demos", "0"], "--demos 0: must be >= 1"),
    "demos_neg": (["--demos", "-1"], "--demos -1: must be >= 1"),
    "eval_episodes_neg": (["--eval-episodes", "-1"], "--eval-episodes -1: must be >= 0"),
    "policy_ema_1": (["--train.policy-ema", "1.0"], "--train.policy-ema 1.0: must be in [0, 1)"),
    "aux_batch_neg": (["--train.aux-batch", "-1"], "--train.aux-batch -1: must be >= 0"),
    "cpu_devices": (["--cpu-devices", "0"], "--cpu-devices 0: must be >= 1"),
    "aux_batch_over": (
        ["--train.aux-batch", "5"],
        "--train.aux-batch 5: must be at most --batch-size 4",
    ),
    "dart_noise_neg": (["--dart-noise", "-0.1"], "--dart-noise -0.1: must be >= 0"),
    "eval_replan_every_0": (["--eval-replan-every", "0"], "--eval-replan-every 0: must be >= 1"),
    "eval_replan_every_over": (  # tiny's chunk is 2
        ["--eval-replan-every", "3"],
        "--eval-replan-every 3: must be at most the chunk, 2 (--model.chunk",
    ),
    "suite": (["--suite", "nope"], "--suite 'nope': no such suite"),
    "tasks": (["--tasks", "nope_task"], "--tasks: nope_task not in suite 'goal'"),
    "model_config": (
        ["--model-config", "/nonexistent/model.json"],
        "--model-config /nonexistent/model.json",
    ),
    "fsdp": (["--mesh", "fsdp", "--fsdp", "3"], "--fsdp 3: must be >= 1 and divide the 1 devices"),
    "fsdp_without_mesh": (["--fsdp", "2"], "--fsdp 2: only with --mesh fsdp"),
    "resume_empty_out": (["--resume"], "has no config.json; nothing to resume"),
}


@pytest.mark.parametrize("row", sorted(TRAIN_ROWS))
def test_train_flag_rows(row, cache, tmp_path, capsys):
    root, _ = cache
    flags, culprit = TRAIN_ROWS[row]
    before = snapshot(root)
    out = tmp_path / "run"
    assert train.main([*TINY, "--data", root, "--out", str(out), *flags]) == 2
    assert culprit in one_line(capsys)
    assert not out.exists()  # no run folder left behind
    assert snapshot(root) == before


# (flags added to `--resume RUN`, culprit)
RESUME_ROWS = {
    "seed": (["--seed", "3"], "--train.seed 3 contradicts train.seed = 0"),
    "lr": (["--train.lr", "0.1"], "--train.lr 0.1 contradicts train.lr = 0.0003"),
    "batch_size": (["--batch-size", "8"], "--train.batch_size 8 contradicts train.batch_size = 4"),
    "scale": (["--scale", "mini"], "--scale 'mini' contradicts scale = 'tiny'"),
    "ablation": (["--no-p2p"], "--train.aux.use_p2p False contradicts train.aux.use_p2p = True"),
    "data": (["--data", "/elsewhere"], "--data.root '/elsewhere' contradicts data.root"),
    "dart": (["--dart-noise", "0.2"], "--data.dart_noise 0.2 contradicts data.dart_noise = 0.0"),
    "bad_steps": (["--steps", "0"], "--steps 0: must be >= 1"),
}


@pytest.mark.parametrize("row", sorted(RESUME_ROWS))
def test_resume_rows(row, cache, tmp_path, capsys):
    root, _ = cache
    run = make_run(str(tmp_path / "run"), root)
    before, data_before = snapshot(run), snapshot(root)
    flags, culprit = RESUME_ROWS[row]
    assert train.main(["--resume", run, *flags]) == 2
    assert culprit in one_line(capsys)
    assert snapshot(run) == before and snapshot(root) == data_before


def test_resume_config_of_an_older_layout_loads(tmp_path):
    """docs/default_run/config.json (written before TrainConfig.aux, data.root / tasks and eval
    were recorded) resumes with its own scale, data folder and TrainConfig."""
    src = os.path.join(os.path.dirname(__file__), "..", "docs", "default_run", "config.json")
    raw = json.load(open(src))
    run = run_config_from_json(raw)
    assert run.scale == "mini" and run.data.suite == "goal"
    assert run.data.root == os.path.dirname(os.path.dirname(raw["data"]["dir"]))
    assert (
        run.train.steps == raw["train"]["steps"] and run.eval.episodes == DATA_DEFAULTS["mini"][1]
    )
    assert run.train.aux.num_clusters == raw["train"]["num_clusters"]
    assert run_config_from_json(json.loads(json.dumps(run_config_to_json(run)))) == run
    folder = tmp_path / "old"
    folder.mkdir()
    (folder / "config.json").write_text(json.dumps(raw))
    args, resumed, _, changes = train.resume_run(["--resume", str(folder)], str(folder))
    assert resumed == run and changes == {}
    args, _, _, changes = train.resume_run(["--resume", str(folder), "--steps", "9"], str(folder))
    assert changes == {"train.steps": [raw["train"]["steps"], 9]}
    assert run.eval.replan_every is None  # a run from before eval.replan_every: whole chunks
    flags = ["--resume", str(folder), "--eval-replan-every", "4"]
    assert train.resume_run(flags, str(folder))[3] == {"eval.replan_every": [None, 4]}


def test_dart_collection_has_its_own_folder_and_is_recorded():
    """A DART collection's labels differ from a plain one's: its cache folder is another one,
    and config.json records its dart_noise (a config.json without it loads as 0)."""
    _, run = train.build_run(["--scale", "tiny", "--data", "/d", "--dart-noise", "0.2"])
    assert run.data.dart_noise == 0.2 and run.data.folder(64) == "/d/64px-dart0.2"
    assert dataclasses.replace(run.data, dart_noise=0.0).folder(16) == "/d/16px"
    raw = json.loads(json.dumps(run_config_to_json(run)))
    assert raw["data"]["dart_noise"] == 0.2 and run_config_from_json(raw) == run
    del raw["data"]["dart_noise"]
    assert run_config_from_json(raw).data.dart_noise == 0.0


def test_help_lists_every_field_with_default_and_docstring(capsys):
    """tyro's --help: every config field (nested: --train.aux.tau-gain), its default, its
    comment; the short aliases of the README commands."""
    with pytest.raises(SystemExit) as e:
        train.parse_args(["--scale", "tiny", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for flag in (
        "--train.lr",
        "--lr",
        "--steps",
        "--train.aux.tau-gain",
        "--train.aux.k",
        "--no-p2p",
        "--no-reorder",
        "--data.root",
        "--data",
        "--demos",
        "--eval-episodes",
        "--model-config",
        "--backbone",
        "--lora-rank",
        "--mesh",
        "--train.keep-checkpoints",
        "--no-progress",
    ):
        assert flag in text, flag
    assert "peak learning rate (default: 0.0003)" in text
    assert "optimizer steps in all (default: 20)" in text  # the tiny preset's value


def test_flags_set_nested_fields():
    args, run = train.build_run(
        [
            "--scale",
            "tiny",
            "--train.lr",
            "1e-3",
            "--steps",
            "7",
            "--train.aux.tau-gain",
            "0.5",
            "--no-dpp",
            "--tasks",
            "a,b",
            "--no-progress",
        ]
    )
    assert (run.train.lr, run.train.steps, run.train.aux.tau_gain) == (1e-3, 7, 0.5)
    assert not run.train.aux.use_dpp and not run.train.aux.use_sdg and not args.progress
    assert run.data.tasks == ("a", "b") and run.data.demos_per_task == 2  # tiny preset
    from leevla_jax.config import TRAIN_DEFAULTS, SCALES

    _, mini = train.build_run([])
    assert mini.scale == "mini" and mini.train == TRAIN_DEFAULTS["mini"]
    assert mini.model == SCALES["mini"] and mini.data.demos_per_task == 50
    assert mini.mesh.cpu_devices == 2  # MESH_DEFAULTS
    # mini's policy re-queries every 4 steps in evaluation (REPLAN_DEFAULTS); tiny: whole chunks
    assert mini.eval.replan_every == 4 and run.eval.replan_every is None
    assert run_config_to_json(mini)["eval"] == {"episodes": 10, "replan_every": 4}
    assert train.build_run(["--eval-replan-every", "8"])[1].eval.replan_every == 8
    # mini's 45-minute budget chooses the steps, unless the command line names them
    assert mini.budget.minutes == 45.0 and run.budget.minutes == 0  # tiny: no budget
    for flags in (["--steps", "300"], ["--train.steps=300"]):
        _, named = train.build_run(flags)
        assert named.train.steps == 300 and named.budget.minutes == 0, flags
    assert train.build_run(["--budget-min", "30"])[1].budget.minutes == 30


def test_budget_flags_checked(capsys):
    """A negative budget or evaluation floor, a budget without a probe (warm-up < 2 steps) or
    over several processes is refused naming the flag."""
    for flags, culprit, processes in (
        (["--budget-min", "-1"], "--budget-min -1.0: must be >= 0", 1),
        (["--budget-min", "5", "--train.warmup-steps", "1"], "--train.warmup-steps >= 2", 1),
        (["--budget-min", "5"], "a single-process run only", 2),
        (["--budget.eval-floor-min", "-1"], "--budget.eval-floor-min -1.0: must be >= 0", 1),
    ):
        _, run = train.build_run(["--scale", "tiny", *flags])
        with pytest.raises(UsageError, match=re.escape(culprit)):
            train.check_run(run, processes)


def test_stray_file_in_data_folder(cache, tmp_path, capsys):
    root = str(tmp_path / "data")
    write_cache(root)
    stray = os.path.join(root, f"{SIZE}px", "goal", "notes.hdf5")
    with open(stray, "wb") as f:
        f.write(b"not an HDF5 file")
    before = snapshot(root)
    out = tmp_path / "run"
    assert (
        train.main(
            [*TINY[:2], "--demos", "2", "--eval-episodes", "0", "--data", root, "--out", str(out)]
        )
        == 2
    )
    assert "notes.hdf5" in one_line(capsys)
    assert not out.exists() and snapshot(root) == before


def corrupt_image_chunk(path, demo="demo_1", key="obs/agentview_rgb"):
    with h5py.File(path, "r") as f:
        info = f[f"data/{demo}/{key}"].id.get_chunk_info(0)
    with open(path, "r+b") as f:
        f.seek(info.byte_offset + info.size // 2 - 32)
        block = bytearray(f.read(64))
        f.seek(info.byte_offset + info.size // 2 - 32)
        f.write(bytes(b ^ 0xFF for b in block))


def edit_action(path, value=333.4, drop_range=False):
    with h5py.File(path, "r+") as f:
        f["data/demo_0/actions"][3, 2] = value
        if drop_range:
            del f["data"].attrs[VALUE_RANGE_ATTR]


# (corruption, culprit pieces in the message)
DATA_ROWS = {
    "image_chunk": (corrupt_image_chunk, ["data/demo_1/obs/agentview_rgb", "corrupted"]),
    "action_value": (edit_action, ["data/demo_0/actions", "333.4", "recorded at collection"]),
    "action_value_old_cache": (
        lambda p: edit_action(p, drop_range=True),
        ["data/demo_0/actions", "333.4", "[-1, 1]"],
    ),
}


@pytest.mark.parametrize("row", sorted(DATA_ROWS))
def test_corrupted_cache_rows(row, tmp_path, capsys):
    """train.py reuses the (complete-looking) cache without collecting, and the loader names
    file / demo / key before anything is compiled."""
    root = str(tmp_path / "data")
    path = write_cache(root)
    corrupt, culprits = DATA_ROWS[row]
    corrupt(path)
    before = snapshot(root)
    out = tmp_path / "run"
    assert train.main([*TINY, "--steps", "2", "--data", root, "--out", str(out)]) == 2
    err = one_line(capsys)
    assert path in err and all(c in err for c in culprits), err
    assert snapshot(root) == before
    assert not (out / "checkpoints").exists()
    with pytest.raises(DatasetError, match="demo_"):  # the library raises the same
        LiberoDataset(path, LoaderConfig(chunk=2, image_size=SIZE))


def test_old_cache_without_checksums_loads(tmp_path):
    """A file written before checksums / value_range (plain gzip chunks, no attribute) loads."""
    path = write_cache(str(tmp_path))
    with h5py.File(path, "r") as src, h5py.File(tmp_path / "old.hdf5", "w") as dst:

        def copy(name, obj):
            if isinstance(obj, h5py.Dataset):
                dst.create_dataset(name, data=obj[()], compression=obj.compression)
            else:
                dst.require_group(name)
            for k, v in obj.attrs.items():
                dst[name].attrs[k] = v

        src.visititems(copy)
        for k, v in src["data"].attrs.items():
            if k != VALUE_RANGE_ATTR:
                dst["data"].attrs[k] = v
        assert not dst["data/demo_0/actions"].fletcher32
    new = LiberoDataset(path, LoaderConfig(chunk=2, image_size=SIZE))
    old = LiberoDataset(str(tmp_path / "old.hdf5"), LoaderConfig(chunk=2, image_size=SIZE))
    np.testing.assert_array_equal(new.raw_actions, old.raw_actions)
    np.testing.assert_array_equal(
        new.get_batch([3, 5])["agentview_rgb"], old.get_batch([3, 5])["agentview_rgb"]
    )


def test_read_only_out(cache, tmp_path, capsys, monkeypatch):
    from leevla_jax import fileio

    root, _ = cache

    def read_only(path, write):
        raise OSError(errno.EROFS, "Read-only file system", path)

    monkeypatch.setattr(fileio, "write_atomic", read_only)
    out = tmp_path / "run"
    assert train.main([*TINY, "--data", root, "--out", str(out)]) == 2
    err = one_line(capsys)
    assert f"--out {out}: not writable (Read-only file system)" in err


def test_full_disk_while_saving_a_checkpoint(tmp_path, monkeypatch):
    """A save that fails (ENOSPC while orbax finalizes) raises one OSError naming the step; the
    last good checkpoint restores, and no temporary folder is left behind."""
    import orbax.checkpoint._src.path.atomicity as atomicity

    from leevla_jax.config import SCALES, TRAIN_DEFAULTS
    from leevla_jax.training.checkpoint import Checkpointer
    from leevla_jax.training.state import abstract_train_state, create_train_state
    import jax

    cfg, tcfg = SCALES["tiny"], TRAIN_DEFAULTS["tiny"]
    state = create_train_state(cfg, tcfg, jax.random.key(0))
    ckpt = Checkpointer(str(tmp_path / "ckpt"))
    ckpt.save(state)
    full = state.replace(step=state.step + 1)

    async def no_space(self):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomicity.AtomicRenameTemporaryPath, "finalize", no_space)
    with pytest.raises(OSError, match="checkpoint of step 1 not written.*No space left"):
        ckpt.save(full)
    monkeypatch.undo()
    assert sorted(os.listdir(tmp_path / "ckpt")) == ["0"]  # no temp debris
    restored, _ = ckpt.restore(abstract_train_state(cfg, tcfg))
    assert int(restored.step) == 0
    assert ckpt.save(full) == 1
    assert sorted(os.listdir(tmp_path / "ckpt")) == ["0", "1"]
    ckpt.close()


EVAL_ROWS = {
    "episodes_0": (["--episodes", "0"], "--episodes 0: must be >= 1", {}),
    "seeds_0": (["--seeds", "0"], "--seeds 0: must be >= 1", {}),
    "no_checkpoint": ([], "no complete checkpoint", {}),
    "truncated_stats": ([], "norm_stats.json", {"stats": "truncated"}),
}


@pytest.mark.parametrize("row", sorted(EVAL_ROWS))
def test_eval_rows(row, cache, tmp_path, capsys):
    root, _ = cache
    flags, culprit, kw = EVAL_ROWS[row]
    run = make_run(str(tmp_path / "run"), root, **kw)
    before = snapshot(run)
    assert eval_cli.main(["--checkpoint", run, "--no-progress", *flags]) == 2
    assert culprit in one_line(capsys)
    assert snapshot(run) == before
    assert sorted(os.listdir(run)) == ["config.json", "norm_stats.json"]  # no checkpoints/


COLLECT_ROWS = {
    "suite": (["--suite", "nope"], "--suite 'nope': no such suite"),
    "tasks": (["--suite", "goal", "--tasks", "nope_task"], "--tasks: nope_task not in suite"),
    "episodes": (["--suite", "goal", "--episodes", "-1"], "--episodes -1: must be >= 1"),
    "batch": (["--suite", "goal", "--batch", "0"], "--batch 0: must be in [1, 128]"),
}


@pytest.mark.parametrize("row", sorted(COLLECT_ROWS))
def test_collect_rows(row, tmp_path, capsys):
    flags, culprit = COLLECT_ROWS[row]
    assert collect_cli.main([*flags, "--out", str(tmp_path / "data")]) == 2
    assert culprit in one_line(capsys)
    assert not (tmp_path / "data").exists()


def test_recollected_cache_file_says_so(tmp_path, capsys):
    """A truncated or key-less cached file is recollected, with a line naming it and why."""
    from test_collect import SUITES, _make

    first = collection.collect_suite(
        "toy",
        2,
        str(tmp_path),
        seed=1,
        image_size=6,
        batch=8,
        make_env=_make,
        suites=SUITES,
        progress=False,
        segment=4,
    )
    a, b = (t.path for t in first.tasks)
    with open(a, "r+b") as f:
        f.truncate(os.path.getsize(a) // 2)
    with h5py.File(b, "r+") as f:
        del f["data/demo_0/actions"]
    capsys.readouterr()
    again = collection.collect_suite(
        "toy",
        2,
        str(tmp_path),
        seed=1,
        image_size=6,
        batch=8,
        make_env=_make,
        suites=SUITES,
        progress=False,
        segment=4,
    )
    err = capsys.readouterr().err
    assert f"recollecting {a}: " in err and f"recollecting {b}: " in err and "actions" in err
    assert not any(t.skipped for t in again.tasks) and all(t.complete for t in again.tasks)


# --- issue 18's remaining gaps: the mesh in config.json, tyro's errors as one line, eval.py's
# typed CLI, the model fields as flags, a full disk during training.


def test_mesh_recorded_and_a_contradicting_resume_refused(cache, tmp_path, capsys):
    """config.json records --mesh / --fsdp; a resume that contradicts them is refused by name
    (run folder unchanged); a config.json without "mesh" (older) takes the flags' mesh."""
    root, _ = cache
    run = make_run(str(tmp_path / "run"), root)
    raw = json.loads((tmp_path / "run" / "config.json").read_text())
    assert raw["mesh"] == {"kind": "auto", "fsdp": None, "cpu_devices": 1}
    before = snapshot(run)
    for flags, culprit in (
        (["--mesh", "fsdp"], "--mesh.kind 'fsdp' contradicts mesh.kind = 'auto'"),
        (["--mesh.fsdp", "1"], "--mesh.fsdp 1 contradicts mesh.fsdp = None"),
    ):
        assert train.main(["--resume", run, *flags]) == 2
        assert culprit in one_line(capsys)
    assert snapshot(run) == before
    _, resumed, _, changes = train.resume_run(["--resume", run], run)
    assert resumed.mesh == run_config_from_json(raw).mesh and changes == {}
    _, resumed, _, changes = train.resume_run(["--resume", run, "--cpu-devices", "2"], run)
    assert resumed.mesh.cpu_devices == 2 and changes == {"mesh.cpu_devices": [1, 2]}
    del raw["mesh"]
    (tmp_path / "run" / "config.json").write_text(json.dumps(raw))
    _, resumed, _, changes = train.resume_run(["--resume", run, "--mesh", "data"], run)
    assert resumed.mesh.kind == "data" and changes == {}
    raw["mesh"] = {"kind": "data", "devices": 4}
    with pytest.raises(ValueError, match=r"unknown mesh keys: \['devices'\]"):
        run_config_from_json(raw)
    _, fsdp = train.build_run(["--scale", "tiny", "--mesh", "fsdp", "--fsdp", "2"])
    assert run_config_to_json(fsdp)["mesh"] == {"kind": "fsdp", "fsdp": 2, "cpu_devices": 1}
    assert run_config_from_json(json.loads(json.dumps(run_config_to_json(fsdp)))) == fsdp


# (flags, culprit): tyro's own errors (type, unknown flag, choice, a config's __post_init__)
TYRO_ROWS = {
    "wrong_type": (["--steps", "abc"], "--steps/--train.steps: invalid literal for int()"),
    "unknown_flag": (["--bogus", "1"], "Unrecognized options: --bogus"),
    "typo": (["--save-evry", "3"], "perhaps you meant --save-every"),
    "choice": (["--mesh", "ring"], "invalid choice 'ring' for argument '--mesh"),
    "missing_value": (["--lr"], "Missing value for argument '--lr"),
    "post_init": (["--train.aux.mc-logits", "x"], "mc_logits must be 'pred' or 'pred_target'"),
    "model_post_init": (["--model.lang-group", "3"], "lang_group must be 1, 2, 4, 8 or 16"),
}


@pytest.mark.parametrize("row", sorted(TYRO_ROWS))
def test_tyro_errors_are_one_line(row, cache, tmp_path, capsys):
    root, _ = cache
    flags, culprit = TYRO_ROWS[row]
    out = tmp_path / "run"
    assert train.main([*TINY, "--data", root, "--out", str(out), *flags]) == 2
    err = one_line(capsys)
    assert err.startswith("train.py: ") and culprit in err and "╭" not in err, err
    assert not out.exists()


def test_tyro_error_on_resume_is_one_line(cache, tmp_path, capsys):
    root, _ = cache
    run = make_run(str(tmp_path / "run"), root)
    before = snapshot(run)
    assert train.main(["--resume", run, "--steps", "x"]) == 2
    assert "--steps/--train.steps: invalid literal" in one_line(capsys)
    assert snapshot(run) == before


def test_model_fields_are_flags(cache, tmp_path, capsys):
    """--model.* sets ModelConfig fields of the scale's model (or of --model-config FILE's);
    the towers stay the preset's; a resume that contradicts the recorded model is refused."""
    from leevla_jax.config import SCALES, config_to_dict

    tiny = SCALES["tiny"]
    _, run = train.build_run(
        [
            "--scale",
            "tiny",
            "--model.chunk",
            "4",
            "--model.backbone.layers",
            "3",
            "--model.decoder.ffn",
            "32",
        ]
    )
    assert (run.model.chunk, run.model.backbone.layers, run.model.decoder.ffn) == (4, 3, 32)
    assert run.model.vision == tiny.vision and run.model.backbone.hidden == tiny.backbone.hidden
    path = tmp_path / "model.json"
    path.write_text(json.dumps(config_to_dict(dataclasses.replace(tiny, head_blocks=1))))
    _, run = train.build_run(["--scale", "mini", "--model-config", str(path), "--model.chunk", "3"])
    assert run.model == dataclasses.replace(tiny, head_blocks=1, chunk=3)
    root, _ = cache
    folder = make_run(str(tmp_path / "run"), root)
    assert train.main(["--resume", folder, "--model.backbone.layers", "3"]) == 2
    assert "--model.backbone.layers 3 contradicts model.backbone.layers = 2" in one_line(capsys)
    _, resumed, _, changes = train.resume_run(["--resume", folder, "--model.chunk", "2"], folder)
    assert resumed.model == tiny and changes == {}  # the recorded value: no change


def run_recording_execution(folder, data_root, replan_every):
    """A make_run folder whose config.json records eval.replan_every = `replan_every`, with a
    step-0 checkpoint of the tiny model (what load_run restores)."""
    import jax

    from leevla_jax.config import SCALES, TRAIN_DEFAULTS
    from leevla_jax.training.checkpoint import Checkpointer
    from leevla_jax.training.state import create_train_state

    make_run(folder, data_root)
    path = os.path.join(folder, "config.json")
    raw = json.load(open(path))
    raw["eval"]["replan_every"] = replan_every
    with open(path, "w") as f:
        json.dump(raw, f)
    ckpt = Checkpointer(os.path.join(folder, "checkpoints"))
    ckpt.save(create_train_state(SCALES["tiny"], TRAIN_DEFAULTS["tiny"], jax.random.key(0)))
    ckpt.close()
    return folder


# (config.json's eval.replan_every, eval.py flags) -> the execution eval.py evaluates with
EXECUTION_ROWS = {
    "recorded": (1, [], (1, None)),
    "recorded_none": (None, [], (None, None)),
    "flag_wins": (1, ["--replan-every", "2"], (2, None)),
    "ensemble_alone_queries_every_step": (1, ["--temporal-ensemble", "0.1"], (None, 0.1)),
}


@pytest.mark.parametrize("row", sorted(EXECUTION_ROWS))
def test_eval_uses_the_runs_chunk_execution(row, cache, tmp_path, monkeypatch):
    """eval.py executes the chunks as the run's config.json says (eval.replan_every) unless an
    execution flag is given; the protocol that reaches run_evaluation is checked, not run."""
    from leevla_jax.evaluation import run_eval

    recorded, flags, expected = EXECUTION_ROWS[row]
    folder = run_recording_execution(str(tmp_path / "run"), cache[0], recorded)
    seen = {}

    def fake_run_evaluation(run, suites, *, out_dir, replan_every, temporal_ensemble, **kw):
        seen["execution"] = (replan_every, temporal_ensemble)
        os.makedirs(out_dir)
        open(os.path.join(out_dir, "results.md"), "w").close()

    monkeypatch.setattr(run_eval, "run_evaluation", fake_run_evaluation)
    assert eval_cli.main(["--checkpoint", folder, "--no-progress", *flags]) == 0
    assert seen["execution"] == expected


def test_eval_rejects_a_recorded_execution_beyond_the_chunk(cache, tmp_path, capsys):
    folder = run_recording_execution(str(tmp_path / "run"), cache[0], 3)  # tiny's chunk is 2
    assert eval_cli.main(["--checkpoint", folder, "--no-progress"]) == 2
    assert "replan_every must be in [1, chunk = 2]" in one_line(capsys)


def test_eval_flags_keep_their_names():
    """eval.py's typed CLI (EvalArgs): every flag of the former argparse CLI, and the commands
    that train.py, bench/learning_curve.py, bench/design_search.py and ablate.py run."""
    args = eval_cli.parse_args(
        [
            "--checkpoint",
            "R",
            "--suite",
            "all",
            "--episodes",
            "4",
            "--seeds",
            "2",
            "--first-seed",
            "100",
            "--tasks",
            "a",
            "b",
            "--videos",
            "0",
            "--out",
            "O",
            "--step",
            "7",
            "--no-progress",
            "--replan-every",
            "2",
            "--temporal-ensemble",
            "0.5",
        ]
    )
    assert args == eval_cli.EvalArgs(
        checkpoint="R",
        suite="all",
        episodes=4,
        seeds=2,
        first_seed=100,
        tasks=("a", "b"),
        videos=0,
        out="O",
        step=7,
        progress=False,
        replan_every=2,
        temporal_ensemble=0.5,
    )
    assert eval_cli.parse_args(["--checkpoint", "R"]) == eval_cli.EvalArgs(checkpoint="R")
    from leevla_jax import ablate

    cmd = ablate.eval_command("baseline", 0, argparse_ns(out="O", suite="goal", episodes=3))
    assert eval_cli.parse_args(cmd[cmd.index("--checkpoint") :]).episodes == 3
    for script in ("learning_curve.py", "design_search.py"):  # their eval.py flags
        with open(os.path.join(os.path.dirname(__file__), "..", "bench", script)) as f:
            text = f.read()
        flags = {f for f in re_flags(text[text.index('eval.py"') :]) if f}
        known = {"--" + f.name.replace("_", "-") for f in dataclasses.fields(eval_cli.EvalArgs)}
        assert flags <= known | {"--no-progress"}, (script, flags - known)


def argparse_ns(**kw):
    import argparse

    return argparse.Namespace(**kw)


def re_flags(text):
    """The "--flag" strings of the first command list in `text` (up to its closing bracket)."""
    import re

    return re.findall(r'"(--[a-z-]+)"', text[: text.index("]")])


# (eval.py flags, culprit)
EVAL_TYRO_ROWS = {
    "suite": (
        ["--checkpoint", "R", "--suite", "nope"],
        "invalid choice 'nope' for argument '--suite'",
    ),
    "type": (["--checkpoint", "R", "--episodes", "x"], "--episodes: invalid literal for int()"),
    "unknown": (["--checkpoint", "R", "--bogus"], "Unrecognized options: --bogus"),
    "required": (["--episodes", "3"], "missing --checkpoint"),
}


@pytest.mark.parametrize("row", sorted(EVAL_TYRO_ROWS))
def test_eval_tyro_errors_are_one_line(row, capsys):
    flags, culprit = EVAL_TYRO_ROWS[row]
    assert eval_cli.main(flags) == 2
    err = one_line(capsys)
    assert err.startswith("eval.py: ") and culprit in err, err


def test_full_disk_during_training(cache, tmp_path, capsys, monkeypatch):
    """train.py when the disk fills: the checkpoint of step 4 (ENOSPC while orbax finalizes),
    then in a second run the metrics row of step 3 (half of it written). Each: one line naming
    the write and the last complete checkpoint (step 2), exit 2, no temporary folder or torn
    row left, the step-2 checkpoint restores. The train step is a stub (no compile): what is
    tested is the writers and train.py's handler."""
    from orbax.checkpoint._src.path import atomicity

    from leevla_jax.training import loop, run_dir

    root, _ = cache

    def stub_step(state, batch, key):
        return state.replace(step=state.step + 1), {
            "loss": np.float32(0.5),
            "action": np.float32(0.5),
        }

    monkeypatch.setattr(loop, "make_train_step", lambda *a, **kw: stub_step)
    finalize = atomicity.AtomicRenameTemporaryPath.finalize

    async def no_space_at_4(self, *a, **kw):
        if os.path.basename(str(self.get_final())) == "4":
            raise OSError(errno.ENOSPC, "No space left on device")
        return await finalize(self, *a, **kw)

    monkeypatch.setattr(atomicity.AtomicRenameTemporaryPath, "finalize", no_space_at_4)
    write = run_dir.MetricsLog._write

    def half_row_at_3(self, data):
        if data.startswith(b'{"step": 3,'):
            os.write(self._fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")
        write(self, data)

    flags = [*TINY, "--data", root, "--steps", "6", "--save-every", "2"]
    for name, culprit, rows in (
        ("ckpt", "checkpoint of step 4 not written", 4),
        ("metrics", "metrics.jsonl: row of step 3 not written", 3),
    ):
        if name == "metrics":
            monkeypatch.setattr(run_dir.MetricsLog, "_write", half_row_at_3)
        out = tmp_path / name
        assert train.main([*flags, "--out", str(out)]) == 2
        err = one_line(capsys)
        assert culprit in err and "No space left on device" in err, err
        assert err.endswith("the last complete checkpoint is step 2"), err
        assert os.listdir(out / "checkpoints") == ["2"]
        assert not [n for n in os.listdir(out) if n.startswith(".tmp")]
        lines = (out / "metrics.jsonl").read_text().splitlines(keepends=True)
        assert [json.loads(x)["step"] for x in lines] == list(range(rows))
        assert all(x.endswith("\n") for x in lines)
    from leevla_jax.evaluation.trained_run import load_run

    assert load_run(str(out)).step == 2


def test_flatten_box_utf8_and_ascii():
    """Both of tyro's drawings (UTF-8 when stdout is UTF-8, ASCII otherwise) flatten alike."""
    from leevla_jax.cli import flatten_box

    utf8 = (
        "╭─ Unrecognized options ─────────────╮\n│ Unrecognized options: --stepz, 3 │\n"
        "│ ──────────────────────────────── │\n│ Perhaps you meant:               │\n"
        "│     --steps, --train.steps INT   │\n│ ──────────────────────────────── │\n"
        "│ For full helptext, run train.py --help │\n╰────────────────────────────────╯\n"
    )
    ascii_ = (
        " Unrecognized options      \n ------------------------- \n"
        "  Unrecognized options: --stepz, 3\n  -----------------------\n"
        "  Perhaps you meant:\n      --steps, --train.steps INT\n  ---------------\n"
        "  For full helptext, run train.py --help\n"
    )
    for text in (utf8, ascii_):
        assert flatten_box(text) == (
            "Unrecognized options: --stepz, 3 (perhaps you meant --steps, --train.steps INT)"
        )
