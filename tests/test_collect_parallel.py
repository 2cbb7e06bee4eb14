"""`python -m leevla_jax.data.collect --workers N` (leevla_jax/data/workers.py): the task split, the summary merge, the worker command line, and
that N worker processes write the same files as one process (toy env here; the real goal scene
behind LEEVLA_SLOW_TESTS=1), a failing worker is reported by name, SIGTERM reaches the children."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from leevla_jax.data import collect as cli
from leevla_jax.data import collection, inspect_task_file, workers
from test_collect import SUITES, _make

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
TOY_WORKER = [sys.executable, os.path.join(HERE, "collect_toy_worker.py")]


def assert_same_files(dir_a: str, dir_b: str) -> int:
    """Every group, dataset (values, dtype, shape) and attribute of every HDF5 file under the two
    folders is equal (the files hold no timings). -> number of datasets compared."""

    def walk(root):
        return sorted(
            os.path.relpath(os.path.join(d, f), root)
            for d, _, fs in os.walk(root)
            for f in fs
            if f.endswith(".hdf5")
        )

    files = walk(dir_a)
    assert files and files == walk(dir_b), (files, walk(dir_b))
    n = 0
    for rel in files:
        with (
            h5py.File(os.path.join(dir_a, rel), "r") as fa,
            h5py.File(os.path.join(dir_b, rel), "r") as fb,
        ):
            names_a, names_b = [], []
            fa.visit(names_a.append)
            fb.visit(names_b.append)
            assert names_a == names_b, rel
            for name in ["/"] + names_a:
                a, b = fa[name], fb[name]
                assert dict(a.attrs).keys() == dict(b.attrs).keys(), (rel, name)
                for k in a.attrs:
                    np.testing.assert_array_equal(
                        a.attrs[k], b.attrs[k], err_msg=f"{rel}:{name}.attrs[{k}]"
                    )
                if isinstance(a, h5py.Dataset):
                    assert a.dtype == b.dtype and a.shape == b.shape, (rel, name)
                    np.testing.assert_array_equal(a[()], b[()], err_msg=f"{rel}:{name}")
                    n += 1
    return n


# -- pure pieces --------------------------------------------------------------------------------

GOAL_HORIZONS = {
    "open_the_drawer": 120,
    "close_the_drawer": 120,
    "press_the_button": 100,
    "put_the_red_block_on_the_plate": 220,
    "put_the_bowl_on_the_plate": 220,
    "put_the_green_block_in_the_basket": 220,
    "put_the_red_block_in_the_basket": 220,
    "put_the_bowl_in_the_basket": 220,
    "stack_the_red_block_on_the_green_block": 220,
    "push_the_green_block_to_the_yellow_zone": 160,
}


def test_split_tasks_balances_by_cost():
    import envs

    goal = envs.SUITES["goal"]
    assert {t: workers.task_cost(t) for t in goal} == GOAL_HORIZONS
    parts = workers.split_tasks(goal, [GOAL_HORIZONS[t] for t in goal], 2)
    # LPT by hand: the six 220s alternate (660 / 660), 160 -> w0, 120 -> w1, 120 -> w1 (780 < 820),
    # 100 -> w0: loads 920 / 900 (name order would give 1 and 2 heavy tasks... 560 / 1260).
    assert parts == [
        [
            "press_the_button",
            "put_the_red_block_on_the_plate",
            "put_the_green_block_in_the_basket",
            "put_the_bowl_in_the_basket",
            "push_the_green_block_to_the_yellow_zone",
        ],
        [
            "open_the_drawer",
            "close_the_drawer",
            "put_the_bowl_on_the_plate",
            "put_the_red_block_in_the_basket",
            "stack_the_red_block_on_the_green_block",
        ],
    ]
    assert [sum(GOAL_HORIZONS[t] for t in p) for p in parts] == [920, 900]
    assert workers.split_tasks(goal, [1.0] * 10, 1) == [goal]
    assert workers.split_tasks(["a", "b"], [1.0, 2.0], 4) == [["b"], ["a"]]  # no empty workers
    assert workers.split_tasks([], [], 2) == []
    with pytest.raises(ValueError, match="2 tasks but 1 costs"):
        workers.split_tasks(["a", "b"], [1.0], 2)
    with pytest.raises(ValueError, match="n >= 1"):
        workers.split_tasks(["a"], [1.0], 0)


def _result(task, **kw):
    return collection.TaskResult(task=task, path=f"out/toy/{task}_demo.hdf5", **kw)


def test_merge_summaries_orders_tasks_and_keeps_the_fields():
    w0 = collection.CollectSummary(
        "toy",
        "out",
        [_result("c", demos=2, attempts=3, successes=2, failures=1, frames=10, seconds=1.0)],
        5.0,
        2.0,
        [{"tasks": ["c"], "batch": 8}],
    )
    w1 = collection.CollectSummary(
        "toy",
        "out",
        [
            _result("a", demos=2, attempts=2, successes=2, frames=7),
            _result("b", skipped=True, demos=4, frames=9),
        ],
        4.0,
        3.0,
        [{"tasks": ["a"], "batch": 8}],
    )
    order = [f"out/toy/{t}_demo.hdf5" for t in "abc"]
    m = collection.merge_summaries(
        [w0.to_json(), w1.to_json()], suite="toy", out_dir="out", order=order, seconds=6.5
    )
    single = collection.CollectSummary(
        "toy",
        "out",
        [w1.tasks[0], w1.tasks[1], w0.tasks[0]],
        6.5,
        3.0,
        [{"worker": 0, "tasks": ["c"], "batch": 8}, {"worker": 1, "tasks": ["a"], "batch": 8}],
    )
    dump = lambda s: json.dumps(s.to_json(), sort_keys=True)  # NaN rate of a skipped task == NaN
    assert dump(m) == dump(single)
    j = m.to_json()
    assert (j["episodes"], j["attempts"], j["frames"], j["skipped"]) == (4, 5, 17, ["b"])
    assert j["expert_success_rate"] == 4 / 5 and j["compile_seconds"] == 3.0
    assert collection.format_summary(m) == collection.format_summary(single)
    assert dump(collection.summary_from_json(j)) == dump(m)
    with pytest.raises(ValueError, match="reported by two workers"):
        collection.merge_summaries(
            [w0.to_json(), w0.to_json()], suite="toy", out_dir="out", order=order, seconds=1.0
        )


def test_worker_argv_forwards_every_option():
    p = cli.build_parser()
    args = p.parse_args(
        [
            "--suite",
            "goal",
            "--episodes",
            "7",
            "--out",
            "/tmp/x",
            "--seed",
            "3",
            "--image-size",
            "16",
            "--batch",
            "12",
            "--action-noise",
            "0.125",
            "--dart-noise",
            "0.25",
            "--segment",
            "5",
            "--tasks",
            "a",
            "b",
            "c",
            "--overwrite",
            "--no-shared",
            "--no-progress",
            "--summary-json",
            "parent.json",
            "--workers",
            "2",
        ]
    )
    child = p.parse_args(cli.worker_argv(args, ["b", "c"], "w0.json"))
    assert vars(child) == {
        **vars(args),
        "tasks": ["b", "c"],
        "summary_json": "w0.json",
        "workers": 1,
    }
    plain = p.parse_args(["--suite", "goal"])
    child = p.parse_args(cli.worker_argv(plain, ["a"], "w.json"))
    assert vars(child) == {**vars(plain), "tasks": ["a"], "summary_json": "w.json", "workers": 1}
    assert 1 <= workers.default_workers() <= 2


def test_worker_environ_sets_the_mjx_flag_and_path():
    env = workers.worker_environ({"XLA_FLAGS": "--foo", "PYTHONPATH": "/elsewhere"})
    assert env["XLA_FLAGS"] == "--foo --xla_cpu_use_fusion_emitters=false"
    assert env["PYTHONPATH"].split(os.pathsep) == [ROOT, "/elsewhere"]


# -- worker processes (toy env) -----------------------------------------------------------------


def _args(out, workers, tasks=None, **kw):
    argv = [
        "--suite",
        "toy",
        "--episodes",
        "3",
        "--out",
        str(out),
        "--seed",
        "1",
        "--image-size",
        "6",
        "--batch",
        "8",
        "--action-noise",
        "0.1",
        "--segment",
        "4",
        "--workers",
        str(workers),
    ]
    return cli.build_parser().parse_args(argv + (["--tasks", *tasks] if tasks else []))


@pytest.fixture(scope="module")
def parallel(tmp_path_factory):
    """The toy suite plus a task whose env cannot be built, over 3 workers (one task each), and
    the two good tasks collected in this process."""
    out = tmp_path_factory.mktemp("parallel")
    single = collection.collect_suite(
        "toy",
        3,
        str(out / "w1"),
        seed=1,
        image_size=6,
        batch=8,
        action_noise=0.1,
        make_env=_make,
        suites=SUITES,
        progress=False,
        segment=4,
    )
    suites = {"toy": SUITES["toy"] + ["broken"]}  # the worker script's make_env raises on "broken"
    merged, failures = cli.collect_parallel(
        _args(out / "w3", 3), suites, cost_of=lambda t: 1.0, python=TOY_WORKER
    )
    return out, single, merged, failures


def test_workers_write_the_files_of_one_process(parallel):
    out, single, merged, _ = parallel
    assert assert_same_files(out / "w1", out / "w3") == 2 * 3 * 11  # files x demos x datasets
    strip = lambda j: {
        k: v for k, v in j.items() if k not in ("out_dir", "seconds", "compile_seconds", "timings")
    }
    a, b = strip(single.to_json()), strip(merged.to_json())
    for t in a["tasks"] + b["tasks"]:
        t["path"] = os.path.basename(t["path"])
        t.pop("seconds")
    assert a == b
    assert sorted(tm["worker"] for tm in merged.timings) == [0, 1]
    assert all(tm["worker_max_rss_mb"] > 0 for tm in merged.timings)


def test_failing_worker_is_named_and_the_others_files_stay(parallel):
    _, _, merged, failures = parallel
    assert len(failures) == 1
    assert "worker 2 (tasks broken) failed with exit code 1" in failures[0]
    assert "no env for task 'broken'" in failures[0]  # the tail of its stderr
    assert [t.task for t in merged.tasks] == ["reach_a", "reach_b"]
    for t in merged.tasks:
        assert t.complete and len(inspect_task_file(t.path).demos) == 3


def test_sigterm_of_the_parent_terminates_the_children(tmp_path):
    child = (
        "import os, sys, time; open(sys.argv[1] + '.tmp', 'w').write(str(os.getpid())); "
        "os.replace(sys.argv[1] + '.tmp', sys.argv[1]); time.sleep(120)"
    )
    pids = [tmp_path / f"pid{w}" for w in range(2)]
    parent = (
        "import sys; from leevla_jax.data import workers\n"
        "with workers.terminate_on_sigterm():\n"
        f"    workers.run_workers([[sys.executable, '-c', {child!r}, p] for p in sys.argv[1:]], {{}})\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", parent, *map(str, pids)],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": ROOT},
    )
    deadline = time.monotonic() + 60
    while not all(p.exists() for p in pids):
        assert time.monotonic() < deadline and proc.poll() is None, "children did not start"
        time.sleep(0.1)
    children = [int(p.read_text()) for p in pids]
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=30) == 128 + signal.SIGTERM
    for pid in children:  # reaped by the parent: gone, not orphaned
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)


# -- the real goal scene ------------------------------------------------------------------------


@pytest.mark.skipif(
    not os.environ.get("LEEVLA_SLOW_TESTS"),
    reason="compiles the real MJX scene 3 times (minutes on 2 cores); set LEEVLA_SLOW_TESTS=1",
)
def test_real_goal_two_workers_equal_one(tmp_path):
    """`python -m leevla_jax.data.collect` of 2 goal tasks x 1 demo at 16x16 with --workers 1 and 2: the
    same HDF5 files, value for value, and the same summary (but for the timings)."""
    tasks = ["open_the_drawer", "press_the_button"]
    summaries = {}
    for w in (1, 2):
        js = tmp_path / f"w{w}.json"
        cmd = [
            sys.executable,
            "-m",
            "leevla_jax.data.collect",
            "--suite",
            "goal",
            "--episodes",
            "1",
            "--image-size",
            "16",
            "--batch",
            "4",
            "--out",
            str(tmp_path / f"w{w}"),
            "--summary-json",
            str(js),
            "--workers",
            str(w),
            "--tasks",
            *tasks,
        ]
        r = subprocess.run(
            cmd, cwd=ROOT, env=workers.worker_environ(os.environ), capture_output=True, text=True
        )
        assert r.returncode == 0, r.stderr[-3000:]
        summaries[w] = json.loads(js.read_text())
    assert assert_same_files(tmp_path / "w1", tmp_path / "w2") == 2 * 11  # files x datasets
    for w, j in summaries.items():
        assert [t["task"] for t in j["tasks"]] == tasks and not j["incomplete"]
        for t in j["tasks"]:
            t["path"] = os.path.basename(t["path"])
            t.pop("seconds")
    keys = (
        "episodes",
        "attempts",
        "frames",
        "expert_success_rate",
        "skipped",
        "incomplete",
        "tasks",
    )
    assert {k: summaries[1][k] for k in keys} == {k: summaries[2][k] for k in keys}
