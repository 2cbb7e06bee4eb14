"""Summarise docs/s16_runs/trace.py's JSON per task: of the episodes whose gripper closed on the
object (fingers stopped by it 5 steps after the close), how many lifted it (tool 1 cm above the closing height) and after
how many closed steps; the demos hold GRIP_HOLD_STEPS (16 before session 16) before lifting.

    python docs/s16_runs/stall_stats.py TRACE.json[.gz]
"""

import gzip
import json
import sys

import numpy as np

for task, eps in json.load(
    (gzip.open if sys.argv[1].endswith(".gz") else open)(sys.argv[1], "rt")
).items():
    on_object = [e for e in eps if e["closed"] and e["rows"][e["first_close_step"] + 5][1] > 0.005]
    missed = [e for e in eps if e["closed"] and e not in on_object]
    rises = [e["closed_steps_before_rise"] for e in on_object if e["closed_steps_before_rise"]]
    print(
        f"{task}: {sum(e['success'] for e in eps)}/{len(eps)} succeeded; closed on the object "
        f"{len(on_object)}; of those never lifted {len(on_object) - len(rises)}, lifted "
        f"{len(rises)} after {sorted(rises)} closed steps (median "
        f"{np.median(rises) if rises else float('nan'):.0f}); closed on nothing {len(missed)} "
        f"(tool-object dz at the close {[e['offset_cm'][2] for e in missed]} cm)"
    )
