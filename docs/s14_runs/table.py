"""Per-task goal success of several evaluations of the same episodes, as a markdown table.

python docs/s14_runs/table.py NAME=RESULTS.json [NAME=RESULTS.json ...]
"""

import json
import sys


def main(args: list[str]) -> None:
    runs = [a.split("=", 1) for a in args]
    res = [json.load(open(p))["suites"]["goal"] for _, p in runs]
    tasks = list(res[0]["tasks"])
    print("| task | " + " | ".join(n for n, _ in runs) + " |")
    print("|---|" + "---|" * len(runs))
    for t in tasks:
        cells = []
        for r in res:
            o = [x for seed in r["tasks"][t]["outcomes"] for x in seed]
            cells.append(f"{sum(o)}/{len(o)}")
        print(f"| {t.replace('_', ' ')} | " + " | ".join(cells) + " |")
    print(
        "| **all** | "
        + " | ".join(f"**{100 * r['success']:.1f} %** ({r['episodes']})" for r in res)
        + " |"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
