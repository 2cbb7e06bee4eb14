"""leevla_jax.data: LIBERO layout round trip, real-LIBERO layout, chunking, normalization,
broken files, atomic writes and the batch iterator (SPEC §5). Synthetic, tiny files only."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import h5py
import numpy as np
import pytest

from leevla_jax.data import (
    BATCH_KEYS,
    DatasetError,
    LiberoDataset,
    LoaderConfig,
    NormStats,
    chunk_indices,
    compute_stats,
    inspect_task_file,
    normalize_actions,
    normalize_proprio,
    read_demo,
    tokenizer,
    unnormalize_actions,
    unnormalize_proprio,
    write_task_file,
)


def make_demo(rng, T, hw=8, joints=6, offset=0):
    """A random demo; ee_pos[:, 0] = offset + t identifies the frame."""
    ee_pos = rng.normal(size=(T, 3))
    ee_pos[:, 0] = offset + np.arange(T)
    act = rng.uniform(-1, 1, size=(T, 7))
    act[:, 6] = rng.choice([-1.0, 1.0], size=T)
    return {
        "obs/agentview_rgb": rng.integers(0, 256, (T, hw, hw, 3), dtype=np.uint8),
        "obs/eye_in_hand_rgb": rng.integers(0, 256, (T, hw, hw, 3), dtype=np.uint8),
        "obs/ee_pos": ee_pos,
        "obs/ee_ori": rng.normal(size=(T, 3)),
        "obs/gripper_states": rng.uniform(0, 0.04, size=(T, 2)),
        "obs/joint_states": rng.normal(size=(T, joints)),
        "actions": act,
    }


@pytest.fixture(scope="module")
def small_dir(tmp_path_factory):
    """Two task files: lengths (3, 12, 5) and (9, 1, 8) — shorter and longer than T = 8."""
    d = tmp_path_factory.mktemp("ds")
    rng = np.random.default_rng(0)
    demos = {}
    off = 0
    for name, lens, instr in (
        ("task_a", (3, 12, 5), "open the top drawer"),
        ("task_b", (9, 1, 8), "put the bowl on the plate"),
    ):
        ds = []
        for L in lens:
            ds.append(make_demo(rng, L, offset=off))
            off += L
        write_task_file(d / f"{name}.hdf5", ds, language_instruction=instr, env_name=name)
        demos[name] = (ds, instr)
    return d, demos


# ----------------------------------------------------------------------------------------------
def test_round_trip_keys_dtypes_attrs(small_dir):
    d, demos = small_dir
    path = d / "task_a.hdf5"
    ds, instr = demos["task_a"]
    for i, src in enumerate(ds):
        got = read_demo(path, i)
        for k, v in src.items():
            np.testing.assert_array_equal(got[k], v, err_msg=k)
        assert got["obs/agentview_rgb"].dtype == np.uint8
        assert got["actions"].dtype == np.float64  # as LIBERO stores them
        np.testing.assert_array_equal(got["dones"], np.r_[np.zeros(len(v) - 1), 1])
        assert got["rewards"].dtype == np.uint8
    with h5py.File(path, "r") as f:
        g = f["data"]
        info = json.loads(g.attrs["problem_info"])
        assert info["language_instruction"] == instr
        assert info["env_name"] == "task_a" and info["num_demos"] == 3
        assert int(g.attrs["num_demos"]) == 3 and int(g.attrs["total"]) == 20
        assert json.loads(g.attrs["env_args"])["env_name"] == "task_a"
        assert [int(g[f"demo_{i}"].attrs["num_samples"]) for i in range(3)] == [3, 12, 5]
        np.testing.assert_array_equal(
            g["demo_1/obs/ee_states"][()],
            np.concatenate([ds[1]["obs/ee_pos"], ds[1]["obs/ee_ori"]], 1),
        )
    info = inspect_task_file(path)
    assert [x.length for x in info.demos] == [3, 12, 5] and info.language_instruction == instr


def test_demo_order_is_numeric(tmp_path):
    rng = np.random.default_rng(1)
    ds = [make_demo(rng, 2, offset=10 * i) for i in range(12)]
    p = write_task_file(tmp_path / "t.hdf5", ds, language_instruction="x", env_name="t")
    names = [x.name for x in inspect_task_file(p).demos]
    assert names == [f"demo_{i}" for i in range(12)]  # demo_10 after demo_9, not after demo_1
    ds_ = LiberoDataset(p, LoaderConfig(image_size=None))
    np.testing.assert_array_equal(
        ds_.raw_proprio[:, 0], np.concatenate([d["obs/ee_pos"][:, 0] for d in ds])
    )


def _write_real_libero(path, rng, T=6, n_demos=2):
    """A file in the exact layout of LIBERO's scripts/create_dataset.py: 128x128 images stored
    upside-down (OpenGL), 7-D Panda joint states, float64 low-dim, uint8 rewards/dones, states,
    robot_states, num_samples / model_file / init_state attrs. Returns the UPRIGHT images."""
    upright = []
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        grp.attrs["env_name"] = "Libero_Kitchen_Tabletop_Manipulation"
        grp.attrs["problem_info"] = json.dumps(
            {
                "problem_name": "libero_kitchen_tabletop_manipulation",
                "domain_name": "robosuite",
                "language_instruction": "open the top drawer of the cabinet",
            }
        )
        grp.attrs["macros_image_convention"] = "opengl"
        grp.attrs["bddl_file_name"] = (
            "libero/bddl_files/libero_goal/open_the_top_drawer_of_the_cabinet.bddl"
        )
        grp.attrs["bddl_file_content"] = "(define (problem x))"
        grp.attrs["env_args"] = json.dumps(
            {"type": 1, "env_name": "x", "problem_name": "y", "bddl_file": "z", "env_kwargs": {}}
        )
        total = 0
        for i in range(n_demos):
            yy, xx = np.mgrid[0:128, 0:128]
            up = np.stack(
                [
                    np.stack([yy * 2 % 256, xx * 2 % 256, (yy + 3 * xx + 40 * t + i) % 256], -1)
                    for t in range(T)
                ]
            ).astype(np.uint8)
            up_w = (255 - up).astype(np.uint8)
            upright.append((up, up_w))
            g = grp.create_group(f"demo_{i}")
            obs = g.create_group("obs")
            ee = rng.normal(size=(T, 6))
            obs.create_dataset("gripper_states", data=rng.normal(size=(T, 2)))
            obs.create_dataset("joint_states", data=rng.normal(size=(T, 7)))
            obs.create_dataset("ee_states", data=ee)
            obs.create_dataset("ee_pos", data=ee[:, :3])
            obs.create_dataset("ee_ori", data=ee[:, 3:])
            obs.create_dataset("agentview_rgb", data=up[:, ::-1, ::-1])  # stored upside-down
            obs.create_dataset("eye_in_hand_rgb", data=up_w[:, ::-1, ::-1])
            g.create_dataset("actions", data=rng.uniform(-1, 1, size=(T, 7)))
            states = rng.normal(size=(T, 47))
            g.create_dataset("states", data=states)
            g.create_dataset("robot_states", data=rng.normal(size=(T, 9)))
            r = np.zeros(T, np.uint8)
            r[-1] = 1
            g.create_dataset("rewards", data=r)
            g.create_dataset("dones", data=r)
            g.attrs["num_samples"] = T
            g.attrs["model_file"] = "<mujoco/>"
            g.attrs["init_state"] = states[0]
            total += T
        grp.attrs["num_demos"] = n_demos
        grp.attrs["total"] = total
    return upright


def test_real_libero_layout_flip_and_resize(tmp_path):
    rng = np.random.default_rng(2)
    upright = _write_real_libero(tmp_path / "open_the_top_drawer_of_the_cabinet_demo.hdf5", rng)
    ds = LiberoDataset(tmp_path, LoaderConfig(image_size=64, chunk=8))  # flip="auto"
    assert ds.mode == "memory" and ds.num_frames == 12
    b = ds.get_batch(np.arange(12))
    # Independent expectation: 2x2 block means of the upright image (INTER_AREA at 2x = box filter).
    want = np.concatenate([u[0] for u in upright]).reshape(12, 64, 2, 64, 2, 3).mean((2, 4))
    assert np.abs(b["agentview_rgb"].astype(float) - want).max() <= 0.5 + 1e-9
    want_w = np.concatenate([u[1] for u in upright]).reshape(12, 64, 2, 64, 2, 3).mean((2, 4))
    assert np.abs(b["eye_in_hand_rgb"].astype(float) - want_w).max() <= 0.5 + 1e-9
    assert tokenizer.decode(b["tokens"][0]) == "open the top drawer of the cabinet"
    # Future frame of t=0 with T=8 in a 6-frame demo: the last frame.
    np.testing.assert_array_equal(b["future_agentview_rgb"][0], b["agentview_rgb"][5])
    # flip=False keeps LIBERO's upside-down storage.
    raw = LiberoDataset(tmp_path, LoaderConfig(image_size=None, flip=False)).get_batch([0])
    np.testing.assert_array_equal(raw["agentview_rgb"][0], upright[0][0][0, ::-1, ::-1])


# ----------------------------------------------------------------------------------------------
def test_chunks_and_future_frames_match_plain_loop(small_dir):
    d, demos = small_dir
    T = 8
    ds = LiberoDataset(d, LoaderConfig(image_size=None, chunk=T))
    b = ds.get_batch(np.arange(ds.num_frames))
    g = 0
    for name in ("task_a", "task_b"):
        src, instr = demos[name]
        ids, mask = tokenizer.encode(instr, ds.max_tokens)
        for demo in src:
            L = len(demo["actions"])
            want_act = normalize_actions(demo["actions"], ds.stats)
            for t in range(L):
                for k in range(T):
                    j = t + k if t + k < L else L - 1
                    np.testing.assert_array_equal(b["actions"][g, k], want_act[j])
                    assert b["action_mask"][g, k] == (t + k < L)
                f = t + T if t + T < L else L - 1
                for key in ("agentview_rgb", "eye_in_hand_rgb"):
                    np.testing.assert_array_equal(b[key][g], demo[f"obs/{key}"][t])
                    np.testing.assert_array_equal(b["future_" + key][g], demo[f"obs/{key}"][f])
                prop = np.concatenate(
                    [demo["obs/ee_pos"][t], demo["obs/ee_ori"][t], demo["obs/gripper_states"][t]]
                )
                np.testing.assert_array_equal(b["proprio"][g], normalize_proprio(prop, ds.stats))
                np.testing.assert_array_equal(b["tokens"][g], ids)
                np.testing.assert_array_equal(b["token_mask"][g], mask)
                g += 1
    assert g == ds.num_frames
    assert set(b) == set(BATCH_KEYS)
    assert b["actions"].dtype == np.float32 and b["tokens"].dtype == np.int32
    assert b["action_mask"].dtype == bool and b["proprio"].shape == (g, 8)


def test_chunk_indices_errors():
    with pytest.raises(ValueError, match="outside its episode"):
        chunk_indices(np.array([3]), np.array([3]), 8)
    with pytest.raises(ValueError, match="chunk"):
        chunk_indices(np.array([0]), np.array([3]), 0)


# ----------------------------------------------------------------------------------------------
def _manual_quantile(x, q):
    """Linear interpolation between order statistics (NumPy's default), by hand."""
    s = sorted(x)
    pos = q * (len(s) - 1)
    lo = int(np.floor(pos))
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (pos - lo)


def test_normalization_stats_round_trip_constant_and_gripper(tmp_path):
    rng = np.random.default_rng(3)
    a = rng.normal(size=(500, 7)) * [1, 2, 3, 0.1, 0.2, 0.3, 1]
    a[:, 4] = 0.25  # constant action dim
    a[:, 6] = rng.choice([-1.0, 1.0], size=500)
    p = rng.normal(size=(500, 8))
    p[:, 7] = -3.0  # constant proprio dim
    s = compute_stats(a, p)
    for j in range(7):
        assert s.action_q01[j] == pytest.approx(_manual_quantile(a[:, j], 0.01), abs=1e-12)
        assert s.action_q99[j] == pytest.approx(_manual_quantile(a[:, j], 0.99), abs=1e-12)
    for j in range(8):
        assert s.proprio_q01[j] == pytest.approx(_manual_quantile(p[:, j], 0.01), abs=1e-12)
    y = normalize_actions(a, s)
    assert y.dtype == np.float32 and np.all(np.abs(y) <= 1)
    np.testing.assert_array_equal(y[:, 4], 0.0)
    np.testing.assert_array_equal(y[:, 6], (a[:, 6] > 0).astype(np.float32))
    # Plain formula for one dimension.
    j = 1
    want = np.clip(2 * (a[:, j] - s.action_q01[j]) / (s.action_q99[j] - s.action_q01[j]) - 1, -1, 1)
    np.testing.assert_allclose(y[:, j], want, atol=1e-6)
    # Inverse: exact on [q01, q99], clipped values come back at the bounds, constants and gripper exact.
    x = unnormalize_actions(y, s)
    clipped = np.clip(a, s.action_q01, s.action_q99)
    np.testing.assert_allclose(x[:, :6], clipped[:, :6], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(x[:, 6], a[:, 6])
    np.testing.assert_array_equal(x[:, 4], np.float32(0.25))
    yy = rng.uniform(-1, 1, size=(100, 8))
    np.testing.assert_allclose(
        normalize_proprio(unnormalize_proprio(yy, s), s)[:, :7], yy[:, :7], atol=1e-6
    )
    np.testing.assert_array_equal(unnormalize_proprio(yy, s)[:, 7], np.float32(-3.0))
    # JSON save / load is lossless.
    s.save(tmp_path / "stats.json")
    s2 = NormStats.load(tmp_path / "stats.json")
    for k in ("action_q01", "action_q99", "proprio_q01", "proprio_q99"):
        np.testing.assert_array_equal(getattr(s, k), getattr(s2, k))
    with open(tmp_path / "bad.json", "w") as fh:
        json.dump({"format_version": 1, "action": {"q01": [0] * 6, "q99": [1] * 7}}, fh)
    with pytest.raises(ValueError, match="bad.json"):
        NormStats.load(tmp_path / "bad.json")


def test_unnormalize_under_jit_matches_numpy():
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(4)
    s = compute_stats(rng.normal(size=(50, 7)), rng.normal(size=(50, 8)))
    y = rng.uniform(-1.2, 1.2, size=(3, 8, 7)).astype(np.float32)
    got = jax.jit(lambda v: unnormalize_actions(v, s))(jnp.asarray(y))
    np.testing.assert_allclose(np.asarray(got), unnormalize_actions(y, s), atol=1e-5)


# ----------------------------------------------------------------------------------------------
def _broken(tmp_path, mutate, name="broken.hdf5"):
    rng = np.random.default_rng(5)
    p = write_task_file(
        tmp_path / name,
        [make_demo(rng, 4), make_demo(rng, 5)],
        language_instruction="pick up the block",
        env_name="t",
        compression=None,
    )
    with h5py.File(p, "a") as f:
        mutate(f)
    return p


def _replace(f, key, data):
    del f[key]
    f[key] = data


BROKEN = {
    "missing_key": (
        lambda f: f.__delitem__("data/demo_1/obs/ee_ori"),
        "demo_1/obs/ee_ori",
        "missing",
    ),
    "misspelled_key": (
        lambda f: f.move("data/demo_1/obs/agentview_rgb", "data/demo_1/obs/agentview_image"),
        "demo_1/obs/agentview_rgb",
        "agentview_image",
    ),
    "image_dtype": (
        lambda f: _replace(
            f, "data/demo_0/obs/eye_in_hand_rgb", np.zeros((4, 8, 8, 3), np.float32)
        ),
        "demo_0/obs/eye_in_hand_rgb",
        "uint8",
    ),
    "action_dtype": (
        lambda f: _replace(f, "data/demo_0/actions", np.zeros((4, 7), np.int64)),
        "demo_0/actions",
        "floating",
    ),
    "action_shape": (
        lambda f: _replace(f, "data/demo_1/actions", np.zeros((5, 6))),
        "demo_1/actions",
        "(T, 7)",
    ),
    "image_shape": (
        lambda f: _replace(f, "data/demo_1/obs/agentview_rgb", np.zeros((5, 8, 8), np.uint8)),
        "demo_1/obs/agentview_rgb",
        "(T, H, W, 3)",
    ),
    "length_mismatch": (
        lambda f: _replace(f, "data/demo_1/obs/agentview_rgb", np.zeros((6, 8, 8, 3), np.uint8)),
        "demo_1/obs/agentview_rgb",
        "length 6 does not match actions' length 5",
    ),
    "empty_demo": (
        lambda f: [
            _replace(
                f,
                f"data/demo_0/{k}",
                np.zeros((0, *f[f"data/demo_0/{k}"].shape[1:]), f[f"data/demo_0/{k}"].dtype),
            )
            for k in (
                "obs/agentview_rgb",
                "obs/eye_in_hand_rgb",
                "obs/ee_pos",
                "obs/ee_ori",
                "obs/gripper_states",
                "obs/joint_states",
                "actions",
                "rewards",
                "dones",
            )
        ],
        "demo_0/actions",
        "empty demo",
    ),
    "num_samples": (
        lambda f: f["data/demo_0"].attrs.__setitem__("num_samples", 9),
        "demo_0/attrs[num_samples]",
        "does not match",
    ),
    "problem_info": (
        lambda f: f["data"].attrs.__setitem__("problem_info", "{not json"),
        "problem_info",
        "not JSON",
    ),
    "no_instruction": (
        lambda f: f["data"].attrs.__setitem__("problem_info", json.dumps({"x": 1})),
        "problem_info",
        "language_instruction",
    ),
    "bad_group": (lambda f: f["data"].create_group("episode_3"), "data/episode_3", "demo_<i>"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_broken_files_name_file_demo_and_key(tmp_path, case):
    mutate, where, what = BROKEN[case]
    p = _broken(tmp_path, mutate)
    for load in (inspect_task_file, lambda q: LiberoDataset(q, LoaderConfig(image_size=None))):
        with pytest.raises(DatasetError) as e:
            load(p)
        msg = str(e.value)
        assert str(p) in msg and where in msg and what in msg, msg


def test_missing_file_and_not_hdf5(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.hdf5"):
        inspect_task_file(tmp_path / "nope.hdf5")
    with pytest.raises(FileNotFoundError, match="no .hdf5"):
        LiberoDataset(tmp_path)
    (tmp_path / "junk.hdf5").write_bytes(b"not an hdf5 file")
    with pytest.raises(DatasetError, match="junk.hdf5"):
        inspect_task_file(tmp_path / "junk.hdf5")


def test_writer_rejects_bad_demos_before_writing(tmp_path):
    rng = np.random.default_rng(6)
    bad = make_demo(rng, 4)
    bad["actions"] = bad["actions"][:3]
    with pytest.raises(DatasetError, match=r"demo_1/.*length 4 does not match actions' length 3"):
        write_task_file(
            tmp_path / "w.hdf5", [make_demo(rng, 3), bad], language_instruction="x", env_name="t"
        )
    nan = make_demo(rng, 3)
    nan["obs/ee_pos"][1, 1] = np.nan
    with pytest.raises(DatasetError, match="demo_0/obs/ee_pos: non-finite"):
        write_task_file(tmp_path / "w.hdf5", [nan], language_instruction="x", env_name="t")
    assert os.listdir(tmp_path) == []  # nothing left behind, not even a temporary


# ----------------------------------------------------------------------------------------------
class _Exploding:
    """A lazy demo sequence whose demo `at` raises: a crash in the middle of a write."""

    def __init__(self, demos, at):
        self.demos, self.at = demos, at

    def __len__(self):
        return len(self.demos)

    def __getitem__(self, i):
        if i == self.at:
            raise KeyboardInterrupt("simulated crash mid-write")
        return self.demos[i]


def test_interrupted_write_leaves_old_file_or_nothing(tmp_path):
    rng = np.random.default_rng(7)
    demos = [make_demo(rng, 3) for _ in range(3)]
    target = tmp_path / "task.hdf5"
    with pytest.raises(KeyboardInterrupt):
        write_task_file(target, _Exploding(demos, 2), language_instruction="x", env_name="t")
    assert os.listdir(tmp_path) == []
    write_task_file(target, demos[:1], language_instruction="old", env_name="t")
    with pytest.raises(KeyboardInterrupt):
        write_task_file(target, _Exploding(demos, 1), language_instruction="new", env_name="t")
    assert os.listdir(tmp_path) == ["task.hdf5"]
    info = inspect_task_file(target)
    assert info.language_instruction == "old" and len(info.demos) == 1


def test_killed_writer_process_leaves_no_file(tmp_path):
    """SIGKILL a writer mid-write: no file under the real name; the next write cleans up."""
    target = tmp_path / "task.hdf5"
    script = textwrap.dedent(f"""
        import sys, time, numpy as np
        from leevla_jax.data import write_task_file
        rng = np.random.default_rng(0)
        def demo():
            return {{"obs/agentview_rgb": rng.integers(0, 256, (4, 8, 8, 3), dtype=np.uint8),
                    "obs/eye_in_hand_rgb": rng.integers(0, 256, (4, 8, 8, 3), dtype=np.uint8),
                    "obs/ee_pos": rng.normal(size=(4, 3)), "obs/ee_ori": rng.normal(size=(4, 3)),
                    "obs/gripper_states": rng.normal(size=(4, 2)),
                    "obs/joint_states": rng.normal(size=(4, 6)), "actions": rng.normal(size=(4, 7))}}
        class Slow:
            def __len__(self): return 5
            def __getitem__(self, i):
                if i == 2:
                    print("MID", flush=True)
                    time.sleep(60)
                return demo()
        write_task_file({str(target)!r}, Slow(), language_instruction="x", env_name="t")
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "MID"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
    left = os.listdir(tmp_path)
    assert "task.hdf5" not in left and len(left) == 1 and left[0].endswith(".tmp")
    rng = np.random.default_rng(8)
    write_task_file(target, [make_demo(rng, 2)], language_instruction="x", env_name="t")
    assert os.listdir(tmp_path) == ["task.hdf5"]


# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def iter_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("iter")
    rng = np.random.default_rng(9)
    off = 0
    for k in range(3):
        ds = []
        for L in rng.integers(4, 15, size=4):
            ds.append(make_demo(rng, int(L), offset=off))
            off += int(L)
        write_task_file(d / f"t{k}.hdf5", ds, language_instruction=f"task {k}", env_name=f"t{k}")
    return d


def _wide_stats():
    """Bounds wide enough that nothing clips: normalized proprio[:, 0] stays a frame id."""
    return NormStats(np.full(7, -1e3), np.full(7, 1e3), np.full(8, -1e3), np.full(8, 1e3))


def test_loader_config_errors(small_dir):
    d, _ = small_dir
    for bad in (
        dict(image_size=0),
        dict(image_size=(4,)),
        dict(chunk=0),
        dict(flip="yes"),
        dict(cache_bytes=-1),
    ):
        with pytest.raises(ValueError):
            LiberoDataset(d, LoaderConfig(**bad))
    with pytest.raises(ValueError, match="longer than max_len"):
        LiberoDataset(d, LoaderConfig(max_tokens=4))
    ds = LiberoDataset(d, LoaderConfig(image_size=None))
    with pytest.raises(ValueError, match="frame indices"):
        ds.get_batch([ds.num_frames])


def test_get_batch_stream_equals_memory(iter_dir):
    mem = LiberoDataset(iter_dir, LoaderConfig(image_size=None), stats=_wide_stats())
    st = LiberoDataset(
        iter_dir, LoaderConfig(image_size=None, cache_bytes=1000), stats=_wide_stats()
    )
    assert (mem.mode, st.mode) == ("memory", "stream")
    frames = np.random.default_rng(0).choice(mem.num_frames, 23, replace=True)
    a, b = mem.get_batch(frames), st.get_batch(frames)
    for k in BATCH_KEYS:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_flip_auto_without_convention_attr(tmp_path):
    rng = np.random.default_rng(12)
    p = tmp_path / "old_libero_demo.hdf5"
    upright = _write_real_libero(p, rng, T=2, n_demos=1)
    with h5py.File(p, "a") as f:
        del f["data"].attrs["macros_image_convention"]
    b = LiberoDataset(p, LoaderConfig(image_size=None)).get_batch([0])
    np.testing.assert_array_equal(b["agentview_rgb"][0], upright[0][0][0])


def test_atomic_path_keeps_old_file_and_cleans_temporaries(tmp_path):
    """fileio.atomic_path: a failing writer leaves the old file and no temporary; temporaries of
    a dead writer are removed by the next write, those of a live one are kept."""
    from leevla_jax import fileio

    target = tmp_path / "out.bin"
    fileio.write_bytes(target, b"old")
    with pytest.raises(RuntimeError, match="boom"):
        with fileio.atomic_path(target) as tmp:
            open(tmp, "wb").write(b"half")
            raise RuntimeError("boom")
    assert target.read_bytes() == b"old" and os.listdir(tmp_path) == ["out.bin"]
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    (tmp_path / f".out.bin.{dead}.0123abcd.tmp").write_bytes(b"stale")
    (tmp_path / f".out.bin.{os.getppid()}.0123abcd.tmp").write_bytes(b"live")
    with fileio.atomic_path(target, suffix=".mp4") as tmp:
        assert tmp.endswith(".tmp.mp4") and os.path.dirname(tmp) == str(tmp_path)
        open(tmp, "wb").write(b"new")
    assert target.read_bytes() == b"new"
    assert sorted(os.listdir(tmp_path)) == sorted(
        ["out.bin", f".out.bin.{os.getppid()}.0123abcd.tmp"]
    )
