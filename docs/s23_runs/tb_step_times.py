"""Seconds a step over intervals of a run, from its TensorBoard events' wall times.

    python docs/s23_runs/tb_step_times.py RUN [EVERY]   (EVERY: steps per interval, default 500)

Reads RUN/tensorboard/events* (TFRecord framing: length, CRC, Event proto, CRC) with
tensorboardX's Event proto; uses the steps that logged the "action" scalar.
"""

import glob
import struct
import sys

from tensorboardX.proto import event_pb2


def events(path):
    with open(path, "rb") as fh:
        while True:
            head = fh.read(12)
            if len(head) < 12:
                return
            (n,) = struct.unpack("<Q", head[:8])
            data = fh.read(n)
            fh.read(4)
            ev = event_pb2.Event()
            ev.ParseFromString(data)
            yield ev


run = sys.argv[1]
wall = {}
for f in sorted(glob.glob(run + "/tensorboard/events*")):
    for ev in events(f):
        if ev.HasField("summary") and any(v.tag.endswith("action") for v in ev.summary.value):
            wall[ev.step] = ev.wall_time
if len(wall) < 2:
    sys.exit(f"{run}/tensorboard: fewer than two logged 'action' steps, no interval to time")
steps = sorted(wall)
every = int(sys.argv[2]) if len(sys.argv) > 2 else 500
prev = steps[0]
for s in steps:
    if s - prev >= every or s == steps[-1]:
        print(f"{prev:6d}-{s:6d}: {(wall[s] - wall[prev]) / (s - prev):.4f} s/step")
        prev = s
