"""Atomic file writes shared by every writer of the project (stats, configs, results, golden
fixtures, images): write a temporary file in the destination folder, then `os.replace` it onto
the destination, so a crash leaves the old file or the new one, never half of one. Standard
library only, so every layer (data, training, evaluation, reference) can use it."""

from __future__ import annotations

import json
import os
import tempfile
from typing import Callable, IO


def write_atomic(path: str | os.PathLike, write: Callable[[IO[bytes]], object]) -> None:
    """Calls `write(binary file)` on a temporary file next to `path` (created with its parent
    folders), fsyncs it and renames it onto `path`."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; outputs are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    write_atomic(path, lambda f: f.write(data))


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj, *, sort_keys: bool = True, indent: int = 1) -> None:
    """JSON with a trailing newline (no NaN: a non-finite float raises ValueError)."""
    write_text(path, json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n")
