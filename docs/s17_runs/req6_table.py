"""Session 17: the req. 6 table of RESULTS session 17 section 4 from the stored result files (run from the repository root)."""

import json

R = "docs/s17_runs/results/"
runs = [
    (
        "LEEVLA, seed 0 (headline, evaluation seed 0)",
        5000,
        R + "headline_50x3.json",
        0,
        R + "hold3_s0.heldout_v4.json",
    ),
    (
        "LEEVLA, seed 1",
        5000,
        R + "leevla_s1.eval50.results.json",
        None,
        R + "hold3_s1.heldout_v4.json",
    ),
    (
        "OFT baseline, seed 0",
        6500,
        R + "oft_s0.eval50.results.json",
        None,
        R + "oft_s0.heldout_v4.json",
    ),
    (
        "OFT baseline, seed 1",
        6500,
        R + "oft_s1.eval50.results.json",
        None,
        R + "oft_s1.heldout_v4.json",
    ),
]
print(
    "| run | steps | held-out L1 ± s.e. | I1 | I2 | I3 | I4 | I5 | I6 | I7 | I8 | I9 | I10 | goal % (500 ep.) |"
)
print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
for name, steps, path, seed, ho in runs:
    try:
        g = json.load(open(path))["suites"]["goal"]["tasks"]
    except FileNotFoundError:
        continue
    h = json.load(open(ho))
    cells, tot = [], 0
    for t, v in g.items():
        o = v["outcomes"]
        o = o[seed] if seed is not None else (o[0] if isinstance(o[0], list) else o)
        cells.append(str(round(100 * sum(o) / len(o))))
        tot += sum(o)
    print(
        f"| {name} | {steps:,} | {h['l1']:.3f} ± {h['l1_se']:.3f} | "
        + " | ".join(cells)
        + f" | **{100 * tot / 500:.1f}** |"
    )
