"""Atomic file writes shared by every writer of the project (stats, configs, results, golden
fixtures, images): write a temporary file in the destination folder, then `os.replace` it onto
the destination, so a crash leaves the old file or the new one, never half of one. Standard
library only, so every layer (data, training, evaluation, reference) can use it."""

from __future__ import annotations

import contextlib
import json
import os
import re
import uuid
from typing import Callable, IO, Iterator


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(path: str | os.PathLike) -> None:
    """Deletes the temporaries `atomic_path` left next to `path` when its writer died (SIGKILL,
    power loss): those whose pid is not a live process. A live writer's temporary is kept."""
    directory, name = os.path.split(os.path.abspath(os.fspath(path)))
    pattern = re.compile(r"^\." + re.escape(name) + r"\.(\d+)\.[0-9a-f]+\.tmp")
    for entry in os.listdir(directory):
        m = pattern.match(entry)
        if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            with contextlib.suppress(FileNotFoundError):
                os.remove(os.path.join(directory, entry))


def _fsync_dir(directory: str) -> None:
    """Makes a rename durable; not every file system lets a folder be opened (then skipped)."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[str]:
    """Yields a temporary path `.<name>.<pid>.<hex>.tmp<suffix>` next to `path` (its folders
    created) for a writer that needs a file name (h5py, opencv); when the block ends without an
    exception the file is fsynced and renamed onto `path`, else it is deleted. `suffix` keeps an
    extension a writer dispatches on (".mp4")."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    remove_stale_temporaries(path)
    tmp = os.path.join(
        directory, f".{os.path.basename(path)}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp{suffix}"
    )
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # outputs are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(directory)


def write_atomic(path: str | os.PathLike, write: Callable[[IO[bytes]], object]) -> None:
    """Calls `write(binary file)` on a temporary file next to `path` and renames it onto `path`."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        write(f)


def write_bytes(path: str | os.PathLike, data: bytes) -> None:
    write_atomic(path, lambda f: f.write(data))


def write_text(path: str | os.PathLike, text: str) -> None:
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | os.PathLike, obj, *, sort_keys: bool = True, indent: int = 1) -> None:
    """JSON with a trailing newline (no NaN: a non-finite float raises ValueError)."""
    write_text(path, json.dumps(obj, indent=indent, sort_keys=sort_keys, allow_nan=False) + "\n")
