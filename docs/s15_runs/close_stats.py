"""Summarise trace.py's JSON: per task, success, and the tool-to-object xy offset where the policy
first closes the gripper (cm; median |dx|, |dy|, the xy norm's median and share within 5 mm)."""

import json, sys
import numpy as np

d = json.load(open(sys.argv[1]))
for task, eps in d.items():
    off = np.array([e["offset_cm_at_first_close"] for e in eps if e["offset_cm_at_first_close"]])
    xy = np.linalg.norm(off[:, :2], axis=1)
    print(
        f"{task}: success {sum(e['success'] for e in eps)}/{len(eps)}, closed in {len(off)}; "
        f"at first close: |dx| {np.median(np.abs(off[:, 0])):.1f}, |dy| {np.median(np.abs(off[:, 1])):.1f}, "
        f"dy mean {off[:, 1].mean():+.1f}, xy norm median {np.median(xy):.1f} cm, within 0.5 cm {np.mean(xy < 0.5):.0%}, "
        f"dz median {np.median(off[:, 2]):+.1f}; phase at close {sorted(set(e['phase_at_first_close'] for e in eps))}; "
        f"first close step median {np.median([e['first_close_step'] for e in eps]):.0f}"
    )
