"""The ablation driver: its rows are the paper's switches, and the table it writes from
results.json files holds the means, stds and noise verdicts a NumPy computation gives."""

import json

import numpy as np
import pytest

from leevla_jax import ablate
from leevla_jax.config import ABLATION_FLAGS


def test_rows_use_known_switches_and_cover_the_paper():
    for row, flags in ablate.ROWS.items():
        assert set(flags) <= set(ABLATION_FLAGS), row
    assert set(ablate.ROWS) == set(ablate.PAPER_GOAL) == set(ablate.LABELS)
    assert ablate.ROWS["full"] == () and ablate.ROWS["full_no_alpha"] == ("alpha",)


def test_dry_run_commands(capsys):
    assert (
        ablate.main(
            [
                "--dry-run",
                "--rows",
                "p2p_no_reorder",
                "--seeds",
                "2",
                "--steps",
                "7",
                "--out",
                "/tmp/x",
            ]
        )
        == 0
    )
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 7  # held-out collection, then train + eval + held-out L1 per seed
    assert "leevla_jax.data.collect" in lines[0] and "--seed 1" in lines[0]
    train0 = lines[1].split()
    for flag in ("--no-mc", "--no-dpp", "--no-sdg", "--no-reorder"):
        assert flag in train0
    assert "--no-p2p" not in train0
    assert train0[train0.index("--seed") + 1] == "0" and train0[train0.index("--steps") + 1] == "7"
    assert "/tmp/x/p2p_no_reorder-s1" in lines[5]
    assert "leevla_jax.evaluation.heldout" in lines[6] and "p2p_no_reorder-s1" in lines[6]


def test_unknown_row_is_refused(capsys):
    assert ablate.main(["--rows", "full,bogus", "--dry-run"]) == 2
    assert "bogus" in capsys.readouterr().err


def _write(out, row, seed, per_task, episodes=10, l1=None):
    tasks = {
        f"t{i}": {"instruction": f"do {i}", "success": float(s)} for i, s in enumerate(per_task)
    }
    entry = {
        "success": float(np.mean(per_task)),
        "std": 0.0,
        "episodes": episodes * len(per_task),
        "tasks": tasks,
    }
    d = out / ablate.run_name(row, seed) / "eval"
    d.mkdir(parents=True)
    (d / "results.json").write_text(json.dumps({"suites": {"goal": entry}, "protocol": {}}))
    if l1 is not None:
        (d / "heldout.json").write_text(json.dumps({"l1": l1, "l1_se": 0.01, "frames": 100}))


def test_table_from_results(tmp_path):
    out, doc = tmp_path / "runs", tmp_path / "ABLATION.md"
    base = np.array(
        [
            [0.2, 0.4, 0.3, 0.1, 0.5, 0.3, 0.2, 0.4, 0.3, 0.3],
            [0.3, 0.3, 0.4, 0.2, 0.4, 0.3, 0.3, 0.3, 0.2, 0.3],
        ]
    )
    full = base + 0.5
    for s in range(2):
        _write(out, "baseline", s, base[s])
        _write(out, "full", s, full[s])
    assert ablate.main(["--table-only", "--seeds", "2", "--out", str(out), "--doc", str(doc)]) == 0
    text = doc.read_text()
    avg = base.mean(axis=1)
    row = next(l for l in text.splitlines() if l.startswith("| baseline (OFT) |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1:11] == [f"{100 * v:.0f}" for v in base.mean(axis=0)]
    assert cells[11] == f"{100 * avg.mean():.1f} ± {100 * avg.std():.1f}"
    full_row = next(l for l in text.splitlines() if l.startswith("| full (+SDG) |"))
    assert f"{100 * (full.mean() - base.mean()):+.1f}" in full_row
    assert "| no |" in full_row  # +50 points, 200 episodes and a 1-point seed spread per row
    assert "+P2P +MC +DPP | — " in text and "not run" in text


def test_noise_floor_matches_binomial_formula():
    a = {"success": 0.5, "std": 0.0, "seeds": 1, "episodes": 100}
    b = {"success": 0.6, "std": 0.0, "seeds": 1, "episodes": 100}
    want = 2 * np.sqrt(0.5 * 0.5 / 100 + 0.6 * 0.4 / 100)
    assert ablate.noise_floor(a, b) == pytest.approx(want)
    # Seed-to-seed spread larger than the binomial error takes over.
    c = dict(a, seeds=3, std=0.2)
    assert ablate.noise_floor(c, b) == pytest.approx(2 * np.sqrt(0.2**2 / 2 + 0.6 * 0.4 / 100))


def test_heldout_columns_and_pooled_seed_noise(tmp_path):
    out, doc = tmp_path / "runs", tmp_path / "ABLATION.md"
    per_task = [0.5] * 10
    l1 = {"baseline": [0.50, 0.54, 0.52], "full": [0.40, 0.43], "p2p": [0.515]}
    for row, values in l1.items():
        for s, v in enumerate(values):
            _write(out, row, s, per_task, l1=v)
    assert ablate.main(["--table-only", "--out", str(out), "--doc", str(doc)]) == 0
    text = doc.read_text()
    # Pooled sample variance over the rows with >= 2 seeds (NumPy, ddof=1 per row).
    ss = sum(((np.array(v) - np.mean(v)) ** 2).sum() for v in l1.values() if len(v) > 1)
    pooled = np.sqrt(ss / sum(len(v) - 1 for v in l1.values() if len(v) > 1))
    assert f"Pooled training-seed std of the held-out L1: {pooled:.4f}." in text

    def cells(label):
        row = next(l for l in text.splitlines() if l.startswith(f"| {label} |"))
        return [c.strip() for c in row.strip("|").split("|")]

    base, full, p2p = cells("baseline (OFT)"), cells("full (+SDG)"), cells("+P2P")
    assert base[15] == f"{np.mean(l1['baseline']):.4f} ± {np.std(l1['baseline']):.4f}"
    d_full = np.mean(l1["full"]) - np.mean(l1["baseline"])
    assert full[16] == f"{d_full:+.4f}"
    assert full[17] == ("yes" if abs(d_full) < 2 * pooled * np.sqrt(1 / 2 + 1 / 3) else "no")
    d_p2p = l1["p2p"][0] - np.mean(l1["baseline"])
    assert p2p[15] == "0.5150" and p2p[16] == f"{d_p2p:+.4f}"
    assert p2p[17] == ("yes" if abs(d_p2p) < 2 * pooled * np.sqrt(1 / 1 + 1 / 3) else "no")
    assert "training seeds per row: baseline 3, p2p 1, full 2" in text


def test_heldout_noise_unknown_without_a_second_seed(tmp_path):
    out, doc = tmp_path / "runs", tmp_path / "ABLATION.md"
    _write(out, "baseline", 0, [0.5] * 10, l1=0.5)
    _write(out, "full", 0, [0.5] * 10, l1=0.4)
    assert ablate.main(["--table-only", "--out", str(out), "--doc", str(doc)]) == 0
    full_row = next(l for l in doc.read_text().splitlines() if l.startswith("| full (+SDG) |"))
    assert "| -0.1000 | ? |" in full_row


def test_rerun_skips_finished_steps_and_adds_up_their_time(tmp_path, monkeypatch):
    """A run with results.json only gets its held-out L1; a finished run nothing; the study's
    seconds add up over invocations."""
    out = tmp_path / "runs"
    _write(out, "full", 0, [0.5] * 10)  # trained + evaluated, no held-out L1
    _write(out, "baseline", 0, [0.5] * 10, l1=0.5)  # finished
    calls = []

    def fake_call(cmd, **kw):
        calls.append(cmd)
        if "leevla_jax.evaluation.heldout" in cmd:
            target = cmd[cmd.index("--out") + 1]
            with open(target, "w") as fh:
                json.dump({"l1": 0.4, "l1_se": 0.01, "frames": 10}, fh)
        return 0

    monkeypatch.setattr(ablate.subprocess, "call", fake_call)
    argv = ["--rows", "baseline,full", "--out", str(out), "--doc", str(tmp_path / "A.md")]
    assert ablate.main(argv) == 0
    assert ["leevla_jax.data.collect" in c for c in calls] == [True, False]
    assert "full-s0" in " ".join(calls[1]) and "leevla_jax.evaluation.heldout" in calls[1]
    assert ablate.main(argv) == 0  # nothing left but the collection check
    assert len(calls) == 3 and "leevla_jax.data.collect" in calls[2]
    study = json.loads((out / "study.json").read_text())
    assert len(study["invocations"]) == 2 and set(study["runs"]) == {"heldout-demos", "full-s0"}
    assert study["runs"]["heldout-demos"]["collect_s"] >= 0
    assert "| 0.4000 |" in (tmp_path / "A.md").read_text()
