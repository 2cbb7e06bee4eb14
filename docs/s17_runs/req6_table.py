"""Session 17: the req. 6 table of RESULTS session 17 section 4 from the stored result files.

    PYTHONPATH=. python docs/s17_runs/req6_table.py   # from the repository root

Per run: its training steps and held-out L1 (the held-out JSON), per-task and overall success on
the 500 episodes of evaluation seed 0 (outcomes read by bench.compare_arms, `FILE@K` = the K-th
evaluation seed of a multi-seed evaluation).
"""

import json

from bench.compare_arms import load_outcomes

R = "docs/s17_runs/results/"
RUNS = (  # name, evaluation, held-out L1
    ("LEEVLA, seed 0 (headline, evaluation seed 0)", "headline_50x3.json@0", "hold3_s0"),
    ("LEEVLA, seed 1", "leevla_s1.eval50.results.json", "hold3_s1"),
    ("OFT baseline, seed 0", "oft_s0.eval50.results.json", "oft_s0"),
    ("OFT baseline, seed 1", "oft_s1.eval50.results.json", "oft_s1"),
)
tasks = [f"I{i}" for i in range(1, 11)]
print(f"| run | steps | held-out L1 ± s.e. | {' | '.join(tasks)} | goal % (500 ep.) |")
print("|---" * (len(tasks) + 4) + "|")
for name, evaluation, heldout in RUNS:
    with open(f"{R}{heldout}.heldout_v4.json") as fh:
        h = json.load(fh)
    outcomes = list(load_outcomes(R + evaluation, "goal").values())
    cells = " | ".join(str(round(100 * o.mean())) for o in outcomes)
    total = sum(int(o.sum()) for o in outcomes) / sum(o.size for o in outcomes)
    print(
        f"| {name} | {h['step']:,} | {h['l1']:.3f} ± {h['l1_se']:.3f} | {cells} | "
        f"**{100 * total:.1f}** |"
    )
