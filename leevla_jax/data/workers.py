"""Process-level parallelism of collection (`python -m leevla_jax.data.collect --workers N`);
evaluation's worker processes (`leevla_jax/evaluation/workers.py`) run through the same
`run_workers`, `worker_environ` and `terminate_on_sigterm`.

One MJX rollout under XLA CPU keeps ~1.07 of this machine's 2 cores busy (docs/DATA.md §5), so
the CLI splits the tasks over N child processes (`python -m leevla_jax.data.collect --tasks
<subset> --workers 1`), each a complete single-process collection, and merges their summaries
(`collection.merge_summaries`). Episode identity does not depend on the batch (envs/collect.py),
so the files equal a single-process collection's. This module: the split, the children's
environment, running them, and stopping them on SIGTERM.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import os
import signal
import sys
import time
from collections.abc import Callable, Sequence

WORKER_STDERR_TAIL = 4000  # characters of a failed worker's stderr quoted in the report


def default_workers() -> int:
    """min(2, usable cores): 2 fills this 2-core machine; more would only duplicate the compile
    (and the physics' memory) on machines of this size. 1 on a single core."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, min(2, cores))


def task_cost(task: str) -> float:
    """Expected cost of collecting `task`: its horizon `max_steps` (envs/tasks.py). The recorded
    mean demo lengths follow it (docs/DATA.md §7.1: drawer / button / push 33–46 frames at
    horizons 100–160, pick-and-place 70–87 at 220), and a slot's steps are the cost."""
    from envs.tasks import TASKS

    return float(TASKS[task].max_steps)


def split_tasks(tasks: Sequence[str], costs: Sequence[float], n: int) -> list[list[str]]:
    """Longest-processing-time split: tasks by decreasing cost (ties: input order), each to the
    worker with the least total cost so far (ties: lowest index). -> at most n non-empty lists,
    each in the input order. Deterministic."""
    if len(tasks) != len(costs):
        raise ValueError(f"split_tasks: {len(tasks)} tasks but {len(costs)} costs")
    if n < 1:
        raise ValueError(f"split_tasks: need n >= 1 workers, got {n}")
    load = [0.0] * n
    owner: dict[int, int] = {}
    for i in sorted(range(len(tasks)), key=lambda i: (-costs[i], i)):
        w = min(range(n), key=lambda w: (load[w], w))
        owner[i] = w
        load[w] += costs[i]
    parts = [[tasks[i] for i in range(len(tasks)) if owner[i] == w] for w in range(n)]
    return [p for p in parts if p]


def worker_environ(environ: dict) -> dict:
    """The workers' environment: the MJX flag (envs/xla.py) and this checkout first on the path,
    so the children run this code whatever the working directory."""
    from envs.xla import with_mjx_flag

    env = with_mjx_flag(environ)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [environ.get("PYTHONPATH", "")] if p])
    return env


@dataclasses.dataclass
class WorkerRun:
    argv: list[str]
    returncode: int | None = None
    seconds: float = 0.0
    max_rss_mb: float = 0.0
    stderr_tail: str = ""


def _pump(src, dst, tail: bytearray) -> None:
    """Copies a child's stderr to ours as it comes (its progress bar stays live) and keeps the
    last WORKER_STDERR_TAIL bytes for the failure report."""
    while True:
        chunk = os.read(src.fileno(), 65536)
        if not chunk:
            return
        try:
            dst.write(
                chunk if not isinstance(dst, io.TextIOBase) else chunk.decode(errors="replace")
            )
            dst.flush()
        except (OSError, ValueError):
            pass
        tail += chunk
        del tail[:-WORKER_STDERR_TAIL]


def run_workers(
    commands: Sequence[list[str]], env: dict, *, poll_s: float = 0.2, stderr=None
) -> list[WorkerRun]:
    """Runs the commands as concurrent child processes and waits for all of them (a failing one
    does not stop the others: their files are complete and a rerun skips them). Their stdout is
    discarded (the parent prints the merged summary), their stderr forwarded to `stderr` (default:
    ours). On any exception in the parent — KeyboardInterrupt, or the SystemExit our SIGTERM
    handler raises — the children still running get SIGTERM, then SIGKILL after 10 s."""
    import subprocess
    import threading

    dst = stderr if stderr is not None else getattr(sys.stderr, "buffer", sys.stderr)
    runs = [WorkerRun(argv=list(c)) for c in commands]
    procs: dict[int, tuple[int, subprocess.Popen, threading.Thread, bytearray, float]] = {}
    try:
        for w, cmd in enumerate(commands):
            p = subprocess.Popen(
                cmd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
            )
            tail = bytearray()
            th = threading.Thread(target=_pump, args=(p.stderr, dst, tail), daemon=True)
            th.start()
            procs[p.pid] = (w, p, th, tail, time.perf_counter())
        while procs:
            for pid in list(procs):
                # wait4 instead of Popen.wait: it also returns the child's peak RSS.
                got, status, usage = os.wait4(pid, os.WNOHANG)
                if got == 0:
                    continue
                w, p, th, tail, t0 = procs.pop(pid)
                p.returncode = os.waitstatus_to_exitcode(status)
                th.join()
                p.stderr.close()
                r = runs[w]
                r.returncode, r.seconds = p.returncode, time.perf_counter() - t0
                r.max_rss_mb = usage.ru_maxrss / 1024  # Linux: KiB
                r.stderr_tail = tail.decode(errors="replace")
            if procs:
                time.sleep(poll_s)
    finally:
        live = [p for _, p, _, _, _ in procs.values()]
        for p in live:
            if p.returncode is None:
                p.terminate()
        deadline = time.monotonic() + 10.0
        for p in live:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    return runs


def tail_lines(text: str, n: int = 15) -> str:
    lines = [ln for ln in text.replace("\r", "\n").split("\n") if ln.strip()]
    return "\n".join("    " + ln for ln in lines[-n:])


def plan_workers(
    suite: str,
    tasks: Sequence[str] | None,
    suites: dict[str, list[str]],
    n: int,
    cost_of: Callable[[str], float] = task_cost,
) -> tuple[list[tuple[str, str]], list[list[str]]]:
    """-> ((suite, task) pairs in collect_suite's order, the workers' task lists (split_tasks))."""
    names = list(suites) if suite == "all" else [suite]
    todo = [(s, t) for s in names for t in suites[s] if tasks is None or t in tasks]
    uniq = list(dict.fromkeys(t for _, t in todo))
    return todo, split_tasks(uniq, [cost_of(t) for t in uniq], n)


@contextlib.contextmanager
def terminate_on_sigterm():
    """SIGTERM raises SystemExit(143) in the main thread while inside, so that run_workers'
    cleanup terminates the children (Ctrl-C raises KeyboardInterrupt there already)."""

    def on_term(signum, frame):
        raise SystemExit(128 + signum)

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
