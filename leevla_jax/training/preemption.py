"""A graceful stop on SIGTERM / SIGINT for the training loop: the step in flight finishes, the
state is checkpointed at that step and train.py exits with 128 + the signal's number, so that
`python train.py --resume RUN` continues bitwise where an uninterrupted run would be (a
scheduler's preemption notice, `kill`, or Ctrl-C lose no steps). A second Ctrl-C raises
KeyboardInterrupt at once: the run then resumes from its last complete checkpoint, as after
SIGKILL.

Only in a single-process run: the processes of a multi-host run would stop at different steps
and leave the others waiting in a collective, so there the signals keep their default action
and a resumed run starts from the last periodic checkpoint.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from typing import Iterator

STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopRequest:
    """Set by the handler: `signum` of the first stop signal received, None before."""

    def __init__(self) -> None:
        self.signum: int | None = None

    def __call__(self, _steps_taken: int = 0) -> bool:
        """The loop's `should_stop`: True once a stop signal has arrived."""
        return self.signum is not None

    @property
    def name(self) -> str:
        return signal.Signals(self.signum).name if self.signum is not None else ""


@contextlib.contextmanager
def stop_on_signals(enabled: bool = True) -> Iterator[StopRequest]:
    """SIGTERM and SIGINT set the yielded StopRequest instead of ending the process, while inside.
    Disabled (or outside the main thread, where Python cannot install handlers) the request stays
    unset and the signals keep their handlers."""
    request = StopRequest()
    if not enabled or threading.current_thread() is not threading.main_thread():
        yield request
        return

    def on_signal(signum, _frame):
        if request.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt  # the second Ctrl-C: stop now, without the checkpoint
        if request.signum is None:
            request.signum = signum
            print(
                f"train.py: {signal.Signals(signum).name}: stopping after this step, with a "
                "checkpoint (Ctrl-C again to stop at once)",
                file=sys.stderr,
                flush=True,
            )

    previous = {s: signal.signal(s, on_signal) for s in STOP_SIGNALS}
    try:
        yield request
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
