"""Small file helpers shared by the golden-vector writers (no pickle anywhere)."""

from __future__ import annotations

import json
import os
import tempfile

import numpy as np


def write_atomic(path: str, write) -> None:
    """Write through a temporary file in the same folder, then rename: never a half file."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; fixtures are meant to be shared
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def write_json(path: str, obj) -> None:
    text = json.dumps(obj, indent=1, sort_keys=True) + "\n"
    write_atomic(path, lambda f: f.write(text.encode()))


def describe(arrays: dict) -> dict:
    """{name: {"dtype", "shape"}} of a dict of arrays (None values are skipped)."""
    return {k: {"dtype": str(np.asarray(v).dtype), "shape": list(np.shape(v))}
            for k, v in arrays.items() if v is not None}
