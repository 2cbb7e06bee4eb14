"""`python -m bench --quick` machinery (bench/run_all.py): cheap sections only, no timed asserts.

The loss-curve summary is checked against NumPy on a synthetic metrics.jsonl; the loader section
must produce its table; the document must carry the machine facts and the command."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bench")
    run = tmp / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"scale": "mini"}))
    rng = np.random.default_rng(0)
    steps = np.arange(0, 300, 10)
    rows = [
        {
            "step": int(s),
            "loss": float(5 - s / 100 + rng.normal(0, 0.1)),
            "action": float(3 - s / 200),
            "p2p": float(1.5 - s / 400),
            "mc": 4.0,
        }
        for s in steps
    ]
    with open(run / "metrics.jsonl", "w") as fh:
        for r in rows:
            fh.write(json.dumps(r) + "\n")
    doc = tmp / "BENCHMARKS.md"
    out = tmp / "results"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench",
            "--quick",
            "--only",
            "loader,curves",
            "--metrics",
            str(run / "metrics.jsonl"),
            "--doc",
            str(doc),
            "--out-dir",
            str(out),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return rows, doc.read_text(), json.loads((out / "results.json").read_text()), out


def test_curves_summary_matches_numpy(quick_run):
    rows, _, raw, _ = quick_run
    cur = raw["results"]["curves"]
    assert cur["points"] == len(rows) and cur["steps"] == rows[-1]["step"]
    for k in ("loss", "action", "p2p", "mc"):
        assert cur["first"][k] == pytest.approx(rows[0][k])
        assert cur["last10_mean"][k] == pytest.approx(np.mean([r[k] for r in rows[-10:]]))


def test_document_has_tables_and_machine(quick_run):
    _, text, raw, out = quick_run
    assert "python -m bench --quick --only loader,curves" in text
    assert f"{os.cpu_count()} CPUs" in text and "Load average" in text
    assert "## Data loader vs train step" in text and "| memory |" in text
    assert "## Loss curves of a mini run" in text and "| action | 3.000 |" in text
    assert "Quick mode" in text and "**Failed**" not in text
    loader = raw["results"]["loader"]["results"]
    assert all(v["batches_per_s"] > 0 for v in loader.values())
    png = out / "mini_loss_curves.png"
    if "![loss curves]" in text:  # matplotlib installed (the `bench` extra)
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_metrics_path_is_reported(tmp_path):
    sys.path.insert(0, ROOT)
    from bench import sections

    with pytest.raises(FileNotFoundError, match="--metrics"):
        sections.find_metrics(str(tmp_path / "missing.jsonl"))
    bad = tmp_path / "m.jsonl"
    bad.write_text('{"step": 0}\nnot json\n')
    with pytest.raises(ValueError, match="m.jsonl:2"):
        sections.read_metrics(str(bad))


def test_expert_bench_merge(tmp_path):
    """`bench.experts --merge`: chunks of keys combine into one summary (counted by hand here);
    a (task, key) reported twice with different outcomes is refused."""
    from bench import experts
    import envs

    task = envs.SUITES["long"][0]
    a = {"per_key": {task: {"0": [True, 150, False], "1": [False, -1, False]}}, "runs": [{"r": 0}]}
    b = {"per_key": {task: {"2": [True, 140, False], "1": [False, -1, False]}}, "runs": [{"r": 1}]}
    for name, res in (("a", a), ("b", b)):
        (tmp_path / f"{name}.json").write_text(json.dumps(res))
    out = tmp_path / "out.json"
    assert (
        experts.main(
            ["--merge", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(out)]
        )
        == 0
    )
    res = json.loads(out.read_text())
    s = res["summary"]["long"][task]
    assert (s["episodes"], s["successes"], s["longest"], s["median"]) == (3, 2, 150, 145)
    assert s["failed_keys"] == [1] and len(res["runs"]) == 2
    b["per_key"][task]["0"] = [False, -1, False]
    (tmp_path / "b.json").write_text(json.dumps(b))
    with pytest.raises(SystemExit, match="key 0"):
        experts.main(
            ["--merge", str(tmp_path / "a.json"), str(tmp_path / "b.json"), "--out", str(out)]
        )


def test_merge_remeasures_only_the_named_sections(quick_run, tmp_path):
    """`--merge --only curves`: the curves come from the new metrics, the loader figures stay
    those of the first run, and each section says which run measured it."""
    import shutil

    rows, _, first, out = quick_run
    results = tmp_path / "results"
    shutil.copytree(out, results)
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("".join(json.dumps(dict(r, action=1.0)) + "\n" for r in rows))
    doc = tmp_path / "BENCHMARKS.md"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench",
            "--quick",
            "--only",
            "curves",
            "--merge",
            "--metrics",
            str(metrics),
            "--doc",
            str(doc),
            "--out-dir",
            str(results),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    raw = json.loads((results / "results.json").read_text())
    assert raw["results"]["loader"] == first["results"]["loader"]
    assert raw["results"]["curves"]["first"]["action"] == 1.0
    assert raw["sections"] == first["sections"]
    text = doc.read_text()
    assert "this run re-measured curves into the run of " + first["started"] in text
    assert f"Measured {first['started']} UTC by `{first['command']}`" in text
    assert text.count("Measured ") == 2
    # A full-mode merge into quick results is refused.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench",
            "--only",
            "curves",
            "--merge",
            "--metrics",
            str(metrics),
            "--doc",
            str(doc),
            "--out-dir",
            str(results),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode != 0 and "quick run" in proc.stderr


def test_compare_arms_matches_welch_and_binomial():
    """bench/compare_arms: arm means, seed std, Welch t / p equal scipy's ttest_ind on the per-seed
    rates; the binomial s.e. and the paired counts equal a plain recount."""
    from scipy import stats

    from bench.compare_arms import compare

    rng = np.random.default_rng(0)
    tasks = ("a", "b")
    arm = lambda p, k: [{t: (rng.random(20) < p).astype(int) for t in tasks} for _ in range(k)]
    arms = {"L": arm(0.7, 3), "O": arm(0.4, 2)}
    out = compare(arms)
    rates = {n: [np.mean(np.concatenate([o[t] for t in tasks])) for o in arms[n]] for n in arms}
    ref = stats.ttest_ind(rates["L"], rates["O"], equal_var=False)
    c = out["comparison"]
    assert c["difference"] == pytest.approx(np.mean(rates["L"]) - np.mean(rates["O"]))
    assert c["t"] == pytest.approx(ref.statistic) and c["p_two_sided"] == pytest.approx(ref.pvalue)
    assert out["arms"]["O"]["seed_std"] == pytest.approx(np.std(rates["O"], ddof=1))
    binom = sum(np.mean([p * (1 - p) for p in rates[n]]) / 40 / len(rates[n]) for n in arms)
    assert c["binomial_se"] == pytest.approx(np.sqrt(binom))
    flat = {n: np.array([np.concatenate([o[t] for t in tasks]) for o in arms[n]]) for n in arms}
    always_l = sum(flat["L"][:, i].all() and not flat["O"][:, i].any() for i in range(40))
    assert c["paired"]["L always, O never"] == always_l


def test_peer_section_markdown():
    """The robosuite peer section renders both sides, the ratios with their targets, and a
    skipped peer as its message (bench/report_md.py)."""
    from bench.report_md import md_peer

    row = lambda v, b, c: {"steps_per_s": v, "all": [v - 1, v, v + 1], "batch": b, "cameras": c}
    res = {
        "robosuite": {"cameras": row(5.0, 1, True), "no_cameras": {"skipped": "no venv"}},
        "ours": {
            "batch128_cameras": row(120.0, 128, True),
            "batch128_no_render": row(150.0, 128, False),
        },
        "ratio_cameras": 24.0,
        "steps": 40,
        "repeats": 3,
        "load_avg_1m_before": 1.0,
        "load_avg_1m_after": 1.5,
    }
    text = md_peer(res)
    assert "| robosuite Lift | 1 | yes | 5.0 (4.0–6.0) |" in text
    assert "| robosuite Lift | 1 | no | skipped: no venv |" in text
    assert "| ours, goal scene | 128 (vmap) | no (physics only) | 150.0 (149.0–151.0) |" in text
    assert "**24.0×** (target ≥ 20×)" in text and "without rendering" not in text


def test_solver_levers_refuses_bad_arguments(capsys):
    """bench.solver_levers names the bad flag and exits 2 before compiling anything."""
    from bench import solver_levers

    assert solver_levers.main(["--batch", "0"]) == 2
    assert "--batch 0" in capsys.readouterr().err
    assert solver_levers.main(["--tolerances", "1e-6", "0"]) == 2
    assert "--tolerances" in capsys.readouterr().err
    assert solver_levers.main(["--variants", "substeps=0"]) == 2
    assert "substeps must be >= 1, got '0'" in capsys.readouterr().err
    assert solver_levers.main(["--variants", "solver=lu"]) == 2
    assert "solver must be cg or newton" in capsys.readouterr().err
    assert solver_levers.main(["--variants", "geom_pairs=4"]) == 2
    assert "'geom_pairs=4' is not one of" in capsys.readouterr().err
    assert solver_levers.parse_variant("solver=newton,max_geom_pairs=4,tolerance=1e-6") == {
        "solver": "newton",
        "max_geom_pairs": 4,
        "tolerance": 1e-6,
    }
    assert solver_levers.parse_variant("base") == {}


def test_step_variants_parses_variants_and_names_bad_ones():
    sys.path.insert(0, ROOT)
    from bench.step_variants import Variant, parse_variant

    got = parse_variant("s2:model=m.json;aux_batch=8;ablate=p2p,mc;policy_ema=0.999")
    assert got == Variant("s2", "m.json", 8, ("p2p", "mc"), 0.999)
    assert parse_variant("default") == Variant("default")
    for bad, message in (
        (":aux_batch=8", "needs a name"),
        ("x:aux_batch", "is not KEY=VALUE"),
        ("x:steps=3", "unknown key 'steps'"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_variant(bad)
