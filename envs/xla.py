"""The one owner of the XLA flag MJX needs on CPU (SPEC §9).

`--xla_cpu_use_fusion_emitters=false` makes MJX 5-60x faster on CPU but slows dense training by
7-20 %, and XLA reads it once, when JAX initializes its CPU backend. So the processes that step
physics (collection, evaluation) set it before anything touches JAX, and `train.py` trains
without it, running its collection and evaluation phases as subprocesses with it
(docs/RESULTS.md, "Throughput"). This module imports nothing from JAX.
"""

from __future__ import annotations

import os
from typing import Mapping

MJX_CPU_FLAG = "--xla_cpu_use_fusion_emitters=false"


def with_mjx_flag(environ: Mapping[str, str]) -> dict[str, str]:
    """A copy of `environ` whose XLA_FLAGS carry the MJX flag (an explicit setting of the same
    option in XLA_FLAGS is left as the user wrote it)."""
    env = dict(environ)
    flags = env.get("XLA_FLAGS", "")
    if "--xla_cpu_use_fusion_emitters" not in flags:
        env["XLA_FLAGS"] = (flags + " " + MJX_CPU_FLAG).strip()
    return env


def without_mjx_flag(environ: Mapping[str, str]) -> dict[str, str]:
    """A copy of `environ` whose XLA_FLAGS lack the MJX flag: the environment train.py's own
    training runs under, for a process started from one that set the flag."""
    env = dict(environ)
    flags = env.get("XLA_FLAGS", "").split()
    env["XLA_FLAGS"] = " ".join(f for f in flags if f != MJX_CPU_FLAG)
    return env


def set_mjx_flag() -> None:
    """Put the flag into this process's XLA_FLAGS; effective only before JAX initializes."""
    os.environ["XLA_FLAGS"] = with_mjx_flag(os.environ)["XLA_FLAGS"]
