"""Timing helpers shared by the benchmarks: medians over repeats, compiled peak memory."""

from __future__ import annotations

import platform
import statistics
import time

import jax


def block(tree):
    return jax.tree_util.tree_map(
        lambda x: x.block_until_ready() if hasattr(x, "block_until_ready") else x, tree
    )


def time_call(fn, *args, repeats: int = 10, warmup: int = 2) -> dict:
    """Median / min / max wall time in ms of fn(*args) after `warmup` calls (compile excluded)."""
    for _ in range(warmup):
        block(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        block(fn(*args))
        times.append((time.perf_counter() - start) * 1e3)
    return {
        "median_ms": statistics.median(times),
        "min_ms": min(times),
        "max_ms": max(times),
        "repeats": repeats,
    }


def compiled_peak_bytes(jitted, *args) -> int:
    """XLA's buffer-assignment peak for one call: arguments + outputs + temporaries (bytes)."""
    stats = jitted.lower(*args).compile().memory_analysis()
    return int(
        stats.argument_size_in_bytes
        + stats.output_size_in_bytes
        + stats.temp_size_in_bytes
        - stats.alias_size_in_bytes
    )


def machine() -> str:
    return (
        f"{platform.processor() or platform.machine()}, {jax.device_count()} x "
        f"{jax.devices()[0].device_kind}, jax {jax.__version__}"
    )
