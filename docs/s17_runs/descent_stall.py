"""Session 17: where the trained default's bowl grasps miss, from session 16's per-step trace
(analysis, not part of the package).

    python docs/s17_runs/descent_stall.py docs/s16_runs/trace_hold3_s0.json.gz [TASK]

Per episode: the tool's offset from the object at the first close (x is the fingers' axis: the
open pads leave 9 cm, the bowl is 6 cm wide), the lowest height above the object the tool reached
before the close and for how many steps it stayed within 5 mm of that height, and the xy offset
when the descent passed 10 cm above the object and at the close (is it corrected on the way down?).
"""

import gzip
import json
import sys

import numpy as np

trace = json.load(gzip.open(sys.argv[1]))
task = sys.argv[2] if len(sys.argv) > 2 else "put_the_bowl_on_the_plate"
print(
    f"{task}: ep success | offset at close x y z (cm) | lowest dz before close (cm), steps there |"
    " |xy| at dz 10 cm -> at close (cm)"
)
for i, ep in enumerate(trace[task]):
    rows = np.asarray(ep["rows"])  # [S, grip, finger x2, tool xyz, object xyz]
    tool, obj = rows[:, 3:6], rows[:, 6:9]
    if not ep["closed"]:
        print(f"{i:2d} {ep['success']!s:5} never closed")
        continue
    c = ep["first_close_step"]  # trace.py's summary
    dz = tool[: c + 1, 2] - obj[: c + 1, 2]
    low = float(dz.min())
    at_low = int((dz < low + 0.005).sum())
    below10 = np.flatnonzero(dz < 0.10)
    xy = lambda t: 100 * float(np.hypot(*(tool[t, :2] - obj[t, :2])))
    start = int(below10[0]) if len(below10) else c
    off = 100 * (tool[c] - obj[c])
    print(
        f"{i:2d} {ep['success']!s:5} | {off[0]:5.1f} {off[1]:5.1f} {off[2]:5.1f} | "
        f"{100 * low:4.1f}, {at_low:2d} | {xy(start):4.1f} -> {xy(c):4.1f}"
    )
