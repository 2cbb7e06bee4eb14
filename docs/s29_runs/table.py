"""Session 29: the per-task table of req. 7's curve (docs/RESULTS.md, session 29, section 1) from the
results.json files of docs/s26_runs, docs/s28_runs and docs/s29_runs. Run from the repository root."""

import json, os

steps = [4000, 8000, 12000, 15000, 18000, 21000, 24000]
cols = [("3,493 (s27)", "docs/s26_runs/results/infer_whole.results.json")]
for s in steps:
    for p in (
        f"docs/s28_runs/results/curve_{s}_ema.results.json",
        f"docs/s29_runs/results/curve_{s}_ema.results.json",
    ):
        if os.path.exists(p):
            cols.append((f"{s:,}", p))
            break
res = [(n, json.load(open(p))["suites"]["goal"]) for n, p in cols]
tasks = list(res[0][1]["tasks"])
print("| task | " + " | ".join(n for n, _ in res) + " |")
print("|---" * (len(res) + 1) + "|")
for t in tasks:
    inst = res[0][1]["tasks"][t]["instruction"]
    print(
        f"| {inst} | "
        + " | ".join(str(round(r["tasks"][t]["success"] * 20)) for _, r in res)
        + " |"
    )
print("| **all** | " + " | ".join(f"**{r['success'] * 100:.1f} %**" for _, r in res) + " |")
