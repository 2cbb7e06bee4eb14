"""Session 18: per task, the frames of a collection and those `clean_chunks` trains on (no frame
of the chunk window [t, t+T) executed otherwise than labelled), and how many demos were jittered.

    python docs/s18_runs/clean_frames.py /tmp/exp/data_j6/64px/goal [T]
"""

import glob
import os
import sys

import h5py
import numpy as np

folder, T = sys.argv[1], int(sys.argv[2]) if len(sys.argv) > 2 else 8
total = kept = 0
print("| task | frames | clean-chunk frames | share | jittered demos |\n|---|---|---|---|---|")
for path in sorted(glob.glob(os.path.join(folder, "*.hdf5"))):
    frames = clean = jittered = demos = 0
    with h5py.File(path, "r") as f:
        for d in f["data"].values():
            a = d["actions"][:]
            e = d["executed_actions"][:] if "executed_actions" in d else a
            bad = np.any(a != e, axis=1)
            n = np.concatenate([[0], np.cumsum(bad)])
            end = np.minimum(np.arange(len(a)) + T, len(a))
            frames, clean = frames + len(a), clean + int(np.sum(n[end] == n[:-1]))
            jittered, demos = jittered + int(bad.any()), demos + 1
    name = os.path.basename(path).removesuffix("_demo.hdf5")
    print(f"| {name} | {frames} | {clean} | {clean / frames:.2f} | {jittered} / {demos} |")
    total, kept = total + frames, kept + clean
print(f"| **all** | {total} | {kept} | {kept / total:.3f} | |")
