"""Reading a Hugging Face-format model directory without torch or network access (SPEC §3).

A directory holds `config.json`, the weights as `model.safetensors` or as shards listed in
`model.safetensors.index.json` (`weight_map`: tensor name -> shard file), and for language
models `tokenizer.json`. Only safetensors are read: `pytorch_model.bin` is a pickle and is
refused (no pickle anywhere in this project).

Tensors are memory-mapped (`np.memmap`) and converted to float32 only when a parameter is
built from them, so a multi-GB checkpoint is never loaded twice. bf16 / f16 / f32 / f64 are
supported (bf16 through `ml_dtypes`, a JAX dependency).
"""

from __future__ import annotations

import dataclasses
import json
import os
import struct

import ml_dtypes
import numpy as np

CONFIG = "config.json"
WEIGHTS = "model.safetensors"
INDEX = "model.safetensors.index.json"
TOKENIZER = "tokenizer.json"
PREPROCESSOR = "preprocessor_config.json"

_DTYPES = {
    "F64": np.float64,
    "F32": np.float32,
    "F16": np.float16,
    "BF16": ml_dtypes.bfloat16,
    "I64": np.int64,
    "I32": np.int32,
    "I16": np.int16,
    "I8": np.int8,
    "U8": np.uint8,
    "BOOL": np.bool_,
}


class HFDirError(ValueError):
    """A model directory that cannot be read (missing / corrupt files)."""


@dataclasses.dataclass(frozen=True)
class TensorInfo:
    file: str
    dtype: str
    shape: tuple[int, ...]
    start: int  # absolute byte offsets in the file
    end: int


def _read_header(path: str) -> dict[str, TensorInfo]:
    try:
        with open(path, "rb") as f:
            raw = f.read(8)
            if len(raw) != 8:
                raise HFDirError(f"{path}: not a safetensors file (shorter than 8 bytes)")
            (n,) = struct.unpack("<Q", raw)
            if n > 100 * 2**20:
                raise HFDirError(f"{path}: not a safetensors file (header length {n})")
            header = json.loads(f.read(n))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise HFDirError(f"{path}: cannot read the safetensors header: {e}") from e
    base = 8 + n
    out = {}
    for name, meta in header.items():
        if name == "__metadata__":
            continue
        if meta["dtype"] not in _DTYPES:
            raise HFDirError(f"{path}: tensor {name!r} has unsupported dtype {meta['dtype']}")
        a, b = meta["data_offsets"]
        out[name] = TensorInfo(path, meta["dtype"], tuple(meta["shape"]), base + a, base + b)
    return out


class HFCheckpoint:
    """config (dict), tensor names -> TensorInfo, `get(name)` -> np.ndarray (float32 for float
    tensors), plus the optional preprocessor config."""

    def __init__(self, directory: str):
        directory = os.fspath(directory)
        if not os.path.isdir(directory):
            raise HFDirError(
                f"{directory}: not a directory (expected a Hugging Face model folder "
                f"with {CONFIG} and *.safetensors)"
            )
        self.directory = directory
        cfg_path = os.path.join(directory, CONFIG)
        if not os.path.isfile(cfg_path):
            raise HFDirError(f"{directory}: no {CONFIG}")
        try:
            with open(cfg_path) as f:
                self.config = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise HFDirError(f"{cfg_path}: not valid JSON: {e}") from e
        self.preprocessor = None
        pre = os.path.join(directory, PREPROCESSOR)
        if os.path.isfile(pre):
            with open(pre) as f:
                self.preprocessor = json.load(f)
        self.tensors = self._index()
        self._maps: dict[str, np.memmap] = {}

    def _index(self) -> dict[str, TensorInfo]:
        d = self.directory
        index = os.path.join(d, INDEX)
        if os.path.isfile(index):
            try:
                with open(index) as f:
                    weight_map = json.load(f)["weight_map"]
            except (OSError, json.JSONDecodeError, KeyError) as e:
                raise HFDirError(f"{index}: no readable 'weight_map': {e}") from e
            shards = sorted(set(weight_map.values()))
            missing = [s for s in shards if not os.path.isfile(os.path.join(d, s))]
            if missing:
                raise HFDirError(f"{index} lists shard files that are missing: {missing}")
            out: dict[str, TensorInfo] = {}
            for s in shards:
                for name, info in _read_header(os.path.join(d, s)).items():
                    if weight_map.get(name) == s:
                        out[name] = info
            absent = sorted(n for n, s in weight_map.items() if n not in out)
            if absent:
                raise HFDirError(f"{index}: tensors not found in their shard: {absent[:20]}")
            return out
        single = os.path.join(d, WEIGHTS)
        if os.path.isfile(single):
            return _read_header(single)
        files = sorted(f for f in os.listdir(d) if f.endswith(".safetensors"))
        if len(files) == 1:
            return _read_header(os.path.join(d, files[0]))
        bins = [f for f in os.listdir(d) if f.endswith((".bin", ".pt", ".pth"))]
        hint = (
            f"; found {bins}: PyTorch pickles are not read (convert them to safetensors)"
            if bins
            else ""
        )
        raise HFDirError(f"{d}: no {WEIGHTS} or {INDEX}{hint}")

    def names(self) -> list[str]:
        return sorted(self.tensors)

    def shape(self, name: str) -> tuple[int, ...]:
        return self.tensors[name].shape

    def get(self, name: str) -> np.ndarray:
        info = self.tensors[name]
        if info.file not in self._maps:
            self._maps[info.file] = np.memmap(info.file, dtype=np.uint8, mode="r")
        raw = self._maps[info.file][info.start : info.end]
        x = np.frombuffer(raw, dtype=_DTYPES[info.dtype]).reshape(info.shape)
        return (
            x.astype(np.float32)
            if np.issubdtype(x.dtype, np.floating) or x.dtype == ml_dtypes.bfloat16
            else np.array(x)
        )

    @property
    def model_type(self) -> str | None:
        return self.config.get("model_type")
