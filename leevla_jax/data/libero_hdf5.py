"""LIBERO's HDF5 demonstration layout (SPEC §5): the one place that writes, reads and validates it.

One file per task, as written by LIBERO's `scripts/create_dataset.py`:

    /data                              attrs: env_name (str), problem_info (JSON str), env_args
                                       (JSON str), macros_image_convention (str), bddl_file_name,
                                       bddl_file_content, num_demos (int), total (int)
    /data/demo_{i}                     attrs: num_samples (int), model_file (str),
                                       init_state (float64[S]) when `states` is present
    /data/demo_{i}/obs/agentview_rgb   uint8  [T, H, W, 3]
    /data/demo_{i}/obs/eye_in_hand_rgb uint8  [T, H, W, 3]
    /data/demo_{i}/obs/ee_pos          float  [T, 3]   end-effector position (m)
    /data/demo_{i}/obs/ee_ori          float  [T, 3]   end-effector orientation, axis-angle (rad)
    /data/demo_{i}/obs/ee_states       float  [T, 6]   concat(ee_pos, ee_ori) (LIBERO duplicates it)
    /data/demo_{i}/obs/gripper_states  float  [T, 2]   finger positions
    /data/demo_{i}/obs/joint_states    float  [T, J]   arm joint positions, J = 6 (ours) or 7 (Panda)
    /data/demo_{i}/actions             float  [T, 7]   Δpos (3), Δaxis-angle (3), gripper (-1 open, +1 close)
    /data/demo_{i}/executed_actions    float  [T, 7]   optional, ours: what was executed when it
                                                       differs from `actions` (a DART collection:
                                                       `actions` are the expert's labels)
    /data/demo_{i}/rewards             uint8  [T]      LIBERO: zeros, last = 1
    /data/demo_{i}/dones               uint8  [T]      LIBERO: zeros, last = 1
    /data/demo_{i}/states              float64[T, S]   optional flattened simulator state
    /data/demo_{i}/robot_states        float  [T, 9]   optional (LIBERO: gripper qpos, eef pos, quat)

`problem_info` holds `problem_name`, `domain_name` and `language_instruction` in LIBERO; our writer
also puts `env_name` and `num_demos` there (the brief asks for them; LIBERO keeps `num_demos` only as
a `data` attribute, which we write too). Real LIBERO images are stored upside-down (OpenGL,
`macros_image_convention == "opengl"`): `read_demo(..., flip=True)` rotates them by 180°.

The writer is atomic (`fileio.atomic_path`): it writes `.<name>.<pid>.<hex>.tmp` in the
destination directory, fsyncs it, and `os.replace`s it onto the destination, so a crash leaves
either the old file or the new one, never a half-written file under the real name. Stale
temporaries of dead writers are removed by the next write to the same destination.

Validation reads only HDF5 metadata (shapes, dtypes, attributes), so opening a file is cheap; every
error is a `DatasetError` that names the file, the demo and the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import cv2
import h5py
import numpy as np

from leevla_jax import fileio

# Observation keys under demo_i/obs and their trailing shapes (None = any size >= 1).
IMAGE_KEYS = ("agentview_rgb", "eye_in_hand_rgb")
LOWDIM_OBS_KEYS = {"ee_pos": (3,), "ee_ori": (3,), "gripper_states": (2,), "joint_states": (None,)}
# Keys under demo_i and their trailing shapes.
DEMO_KEYS = {"actions": (7,), "rewards": (), "dones": ()}
OPTIONAL_DEMO_KEYS = {"states": (None,), "robot_states": (None,), "executed_actions": (7,)}
ACTION_DIM = 7
PROPRIO_DIM = 8  # ee_pos (3), ee_ori (3), gripper_states (2): SPEC §3
DEMO_RE = re.compile(r"^demo_(\d+)$")


class DatasetError(ValueError):
    """A demonstration file does not follow the layout; the message names file, demo and key."""


def _where(path: str | os.PathLike, demo: str | None = None, key: str | None = None) -> str:
    out = f"{os.fspath(path)}"
    if demo is not None:
        out += f": data/{demo}"
    if key is not None:
        out += f"/{key}" if demo is not None else f": {key}"
    return out


# --------------------------------------------------------------------------------------------
# Validation of one demo's shapes and dtypes (shared by the writer and the reader).
# --------------------------------------------------------------------------------------------


def _check_array(path, demo, key, shape, dtype, trailing, *, kind: str) -> int:
    """Checks one array's dtype kind and trailing shape; returns its length T."""
    where = _where(path, demo, key)
    dtype = np.dtype(dtype)
    if kind == "image":
        if dtype != np.uint8:
            raise DatasetError(f"{where}: dtype must be uint8 (LIBERO images), got {dtype}")
        if len(shape) != 4 or shape[3] != 3 or shape[1] < 1 or shape[2] < 1:
            raise DatasetError(f"{where}: shape must be (T, H, W, 3), got {tuple(shape)}")
    elif kind == "float":
        if dtype.kind != "f":
            raise DatasetError(f"{where}: dtype must be floating point, got {dtype}")
    elif kind == "flag":  # rewards / dones: LIBERO writes uint8; accept any number or bool
        if dtype.kind not in "biuf":
            raise DatasetError(f"{where}: dtype must be numeric or bool, got {dtype}")
    if kind != "image":
        if len(shape) != 1 + len(trailing):
            raise DatasetError(
                f"{where}: shape must be (T{''.join(', ' + ('D' if d is None else str(d)) for d in trailing)}),"
                f" got {tuple(shape)}"
            )
        for got, want in zip(shape[1:], trailing):
            if (want is None and got < 1) or (want is not None and got != want):
                raise DatasetError(
                    f"{where}: shape must be (T{''.join(', ' + ('D' if d is None else str(d)) for d in trailing)}),"
                    f" got {tuple(shape)}"
                )
    return int(shape[0])


def _missing(path, demo, key, present: Sequence[str]) -> DatasetError:
    close = difflib.get_close_matches(key, list(present), n=1, cutoff=0.5)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return DatasetError(
        f"{_where(path, demo, key)}: missing key{hint} "
        f"(present: {', '.join(sorted(present)) or 'none'})"
    )


def _check_demo_meta(
    path, demo: str, get, present: Sequence[str] = ()
) -> tuple[int, tuple[int, int]]:
    """Validates one demo given `get(key) -> (shape, dtype) or None`; returns (T, (H, W)).

    present: the keys the demo actually has (for the error message of a missing key).
    """
    lengths: dict[str, int] = {}
    hw = None
    for key in IMAGE_KEYS:
        meta = get(f"obs/{key}")
        if meta is None:
            raise _missing(path, demo, "obs/" + key, present)
        lengths[f"obs/{key}"] = _check_array(path, demo, f"obs/{key}", *meta, None, kind="image")
        if hw is None:
            hw = (int(meta[0][1]), int(meta[0][2]))
        elif hw != (int(meta[0][1]), int(meta[0][2])):
            raise DatasetError(
                f"{_where(path, demo, 'obs/' + key)}: image size {tuple(meta[0][1:3])} differs from "
                f"obs/{IMAGE_KEYS[0]}'s {hw}"
            )
    for key, trailing in LOWDIM_OBS_KEYS.items():
        meta = get(f"obs/{key}")
        if meta is None:
            raise _missing(path, demo, "obs/" + key, present)
        lengths[f"obs/{key}"] = _check_array(
            path, demo, f"obs/{key}", *meta, trailing, kind="float"
        )
    for key, trailing in DEMO_KEYS.items():
        meta = get(key)
        if meta is None:
            raise _missing(path, demo, key, present)
        kind = "float" if key == "actions" else "flag"
        lengths[key] = _check_array(path, demo, key, *meta, trailing, kind=kind)
    for key, trailing in OPTIONAL_DEMO_KEYS.items():
        meta = get(key)
        if meta is not None:
            lengths[key] = _check_array(path, demo, key, *meta, trailing, kind="float")
    n = lengths["actions"]
    if n == 0:
        raise DatasetError(f"{_where(path, demo, 'actions')}: empty demo (0 steps)")
    for key, length in lengths.items():
        if length != n:
            raise DatasetError(
                f"{_where(path, demo, key)}: length {length} does not match actions' length {n}"
            )
    return n, hw


def validate_demo(demo: Mapping[str, np.ndarray], *, path="<demo>", name="demo_0") -> int:
    """Validates an in-memory demo dict (keys as in the file, e.g. "obs/ee_pos"); returns T."""

    def get(key):
        if key not in demo:
            return None
        a = np.asarray(demo[key])
        return a.shape, a.dtype

    unknown = (
        set(demo)
        - {f"obs/{k}" for k in (*IMAGE_KEYS, *LOWDIM_OBS_KEYS, "ee_states")}
        - set(DEMO_KEYS)
        - set(OPTIONAL_DEMO_KEYS)
    )
    if unknown:
        raise DatasetError(
            f"{_where(path, name, sorted(unknown)[0])}: unknown key "
            f"(known: obs/{{{', '.join((*IMAGE_KEYS, *LOWDIM_OBS_KEYS))}}}, "
            f"{', '.join((*DEMO_KEYS, *OPTIONAL_DEMO_KEYS))})"
        )
    n, _ = _check_demo_meta(path, name, get, list(demo))
    return n


# --------------------------------------------------------------------------------------------
# Writer.
# --------------------------------------------------------------------------------------------


def write_task_file(
    path: str | os.PathLike,
    demos: Sequence[Mapping[str, np.ndarray]],
    *,
    language_instruction: str,
    env_name: str,
    problem_name: str | None = None,
    domain_name: str = "leevla_mjx",
    env_args: Mapping[str, Any] | None = None,
    demo_attrs: Sequence[Mapping[str, Any]] | None = None,
    compression: str | None = "gzip",
    compression_opts: int | None = 1,
    image_convention: str = "opencv",
    chunk_frames: int = 16,
) -> str:
    """Writes one task's demos atomically in LIBERO's layout (module docstring). Returns the path.

    demos: sequence of dicts with keys "obs/agentview_rgb" u8[T,H,W,3], "obs/eye_in_hand_rgb",
      "obs/ee_pos" [T,3], "obs/ee_ori" [T,3], "obs/gripper_states" [T,2], "obs/joint_states" [T,J],
      "actions" [T,7], optional "rewards"/"dones" [T] (default: LIBERO's zeros with last = 1),
      optional "states" [T,S] (its first row becomes the `init_state` attr) and "robot_states".
      Float arrays are stored as float64 (as LIBERO does).
    demo_attrs: optional extra attributes per demo (e.g. the episode's seed).
    compression: h5py filter for the image datasets ("gzip", "lzf" or None; LIBERO's own files are
      uncompressed; h5py reads either transparently). Our flat-shaded renders compress well.
    image_convention: stored as `macros_image_convention`; ours are "opencv" (row 0 = top), real
      LIBERO is "opengl" (upside-down).
    chunk_frames: HDF5 chunk length (frames) of the compressed image datasets: small enough that a
      random frame read decompresses little, large enough to compress well.
    """
    path = os.fspath(path)
    if not isinstance(language_instruction, str) or not language_instruction:
        raise ValueError(f"{path}: language_instruction must be a non-empty str")
    if len(demos) == 0:
        raise ValueError(f"{path}: no demos to write")
    if demo_attrs is not None and len(demo_attrs) != len(demos):
        raise ValueError(f"{path}: demo_attrs has {len(demo_attrs)} entries for {len(demos)} demos")
    num_demos = len(demos)
    problem_info = {
        "problem_name": problem_name or env_name,
        "domain_name": domain_name,
        "language_instruction": language_instruction,
        "env_name": env_name,
        "num_demos": num_demos,
    }
    with fileio.atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        grp = f.create_group("data")
        grp.attrs["env_name"] = env_name
        grp.attrs["problem_info"] = json.dumps(problem_info)
        grp.attrs["env_args"] = json.dumps(
            {
                "type": 1,
                "env_name": env_name,
                "problem_name": problem_info["problem_name"],
                "bddl_file": "",
                "env_kwargs": dict(env_args or {}),
            }
        )
        grp.attrs["macros_image_convention"] = image_convention
        grp.attrs["bddl_file_name"] = ""
        grp.attrs["bddl_file_content"] = ""
        total = 0
        ranges: dict[str, list] = {}
        for i in range(num_demos):
            demo = demos[i]  # a lazy Sequence may build demos one by one
            name = f"demo_{i}"
            demo = {k: np.asarray(v) for k, v in demo.items()}
            if "actions" in demo and demo["actions"].ndim >= 1 and len(demo["actions"]):
                last = np.zeros(len(demo["actions"]), np.uint8)
                last[-1] = 1  # LIBERO's sparse success reward / done flag
                demo.setdefault("rewards", last)
                demo.setdefault("dones", last)
            n = validate_demo(demo, path=path, name=name)
            for key in ("actions", *(f"obs/{k}" for k in LOWDIM_OBS_KEYS), "executed_actions"):
                if key in demo and not np.all(np.isfinite(demo[key])):
                    raise DatasetError(f"{_where(path, name, key)}: non-finite values")
            g = grp.create_group(name)
            obs = g.create_group("obs")
            for key in IMAGE_KEYS:
                img = np.ascontiguousarray(demo[f"obs/{key}"])
                obs.create_dataset(
                    key,
                    data=img,
                    compression=compression,
                    compression_opts=compression_opts if compression == "gzip" else None,
                    chunks=(min(n, chunk_frames), *img.shape[1:]),
                    fletcher32=True,
                )
            for key in LOWDIM_OBS_KEYS:
                obs.create_dataset(key, data=demo[f"obs/{key}"].astype(np.float64), fletcher32=True)
                _widen(ranges, f"obs/{key}", demo[f"obs/{key}"])
            obs.create_dataset(
                "ee_states",
                data=np.concatenate([demo["obs/ee_pos"], demo["obs/ee_ori"]], axis=1).astype(
                    np.float64
                ),
            )
            g.create_dataset("actions", data=demo["actions"].astype(np.float64), fletcher32=True)
            _widen(ranges, "actions", demo["actions"])
            g.create_dataset("rewards", data=demo["rewards"])
            g.create_dataset("dones", data=demo["dones"])
            if "states" in demo:
                g.create_dataset("states", data=demo["states"].astype(np.float64))
                g.attrs["init_state"] = demo["states"][0].astype(np.float64)
            if "robot_states" in demo:
                g.create_dataset("robot_states", data=demo["robot_states"].astype(np.float64))
            if "executed_actions" in demo:
                g.create_dataset(
                    "executed_actions",
                    data=demo["executed_actions"].astype(np.float64),
                    fletcher32=True,
                )
            g.attrs["num_samples"] = n
            g.attrs["model_file"] = ""
            for k, v in (demo_attrs[i] if demo_attrs is not None else {}).items():
                g.attrs[k] = v
            total += n
        grp.attrs["num_demos"] = num_demos
        grp.attrs["total"] = total
        grp.attrs[VALUE_RANGE_ATTR] = json.dumps(ranges)
    return path


# --------------------------------------------------------------------------------------------
# Integrity: checksums and the recorded value range.
# --------------------------------------------------------------------------------------------
#
# Files written here carry an HDF5 Fletcher-32 checksum on every image, action and proprio chunk
# (HDF5 verifies it on read: a flipped byte becomes a read error, which the readers turn into a
# DatasetError naming file, demo and key), and `data.attrs[value_range]`: JSON {key: [[min per
# column], [max per column]]} over all demos of the low-dimensional keys, recorded at writing.
# `read_lowdim` checks every value against it, which also catches a value edited through HDF5
# (the checksum is then recomputed). Older caches (and real LIBERO files) have neither: their
# weaker check is finiteness and actions within the controller's [-1, 1] (LIBERO's OSC
# commands and our collection are clipped to it).

VALUE_RANGE_ATTR = "value_range"
ACTION_BOUND = 1.0


def _widen(ranges: dict, key: str, values: np.ndarray) -> None:
    v = np.asarray(values, np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    if key in ranges:
        lo, hi = np.minimum(lo, ranges[key][0]), np.maximum(hi, ranges[key][1])
    ranges[key] = [np.asarray(lo).tolist(), np.asarray(hi).tolist()]


def _read(path, demo: str, key: str, ds, index=()):
    """ds[index] with a read failure (bad checksum, corrupted compressed chunk) as a DatasetError
    naming file / demo / key."""
    try:
        return ds[index]
    except OSError as e:
        raise DatasetError(
            f"{_where(path, demo, key)}: unreadable, the file is corrupted "
            f"({str(e).splitlines()[0]}); delete it to have it recollected"
        ) from e


def _check_range(path, demo: str, key: str, values: np.ndarray, recorded: dict | None) -> None:
    if recorded is not None and key in recorded:
        lo, hi = (np.asarray(x, np.float64) for x in recorded[key])
        bad = (values < lo) | (values > hi)
        if bad.any():
            r, c = (int(i[0]) for i in np.nonzero(bad))
            raise DatasetError(
                f"{_where(path, demo, key)}: value {values[r, c]!r} at row {r}, column {c} is "
                f"outside the range [{lo[c]!r}, {hi[c]!r}] recorded at collection; the file "
                "is corrupted, delete it to have it recollected"
            )
    elif key == "actions" and np.abs(values).max(initial=0.0) > ACTION_BOUND:
        r, c = (int(i[0]) for i in np.nonzero(np.abs(values) > ACTION_BOUND))
        raise DatasetError(
            f"{_where(path, demo, key)}: value {values[r, c]!r} at row {r}, column "
            f"{c} is outside the controller's [-1, 1]"
        )


def _recorded_range(path, f) -> dict | None:
    raw = f["data"].attrs.get(VALUE_RANGE_ATTR)
    if raw is None:
        return None
    try:
        return json.loads(_attr_str(raw))
    except json.JSONDecodeError as e:
        raise DatasetError(
            f"{_where(path, None, f'data.attrs[{VALUE_RANGE_ATTR}]')}: not JSON ({e})"
        ) from e


# --------------------------------------------------------------------------------------------
# Reader.
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class DemoInfo:
    """Metadata of one validated demo."""

    name: str  # "demo_{i}"
    length: int  # T
    image_hw: tuple[int, int]
    joint_dim: int


@dataclasses.dataclass(frozen=True)
class TaskFileInfo:
    """Metadata of one validated task file (no pixel data read)."""

    path: str
    language_instruction: str
    env_name: str
    problem_info: dict
    image_convention: str | None
    demos: tuple[DemoInfo, ...]
    attrs: dict

    @property
    def num_frames(self) -> int:
        return sum(d.length for d in self.demos)


def _demo_sort_key(path, name: str) -> int:
    m = DEMO_RE.match(name)
    if not m:
        raise DatasetError(f"{_where(path, name)}: unexpected group (expected demo_<i>)")
    return int(m.group(1))


def _attr_str(v) -> str:
    return v.decode("utf-8") if isinstance(v, bytes) else str(v)


def inspect_task_file(path: str | os.PathLike) -> TaskFileInfo:
    """Opens and validates a task file's structure (shapes, dtypes, attributes; no pixel data).

    Raises DatasetError naming the file, demo and key on any problem, FileNotFoundError when the
    file does not exist.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: dataset file not found")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path}: not a readable HDF5 file ({e})") from e
    with f:
        if "data" not in f:
            raise DatasetError(f"{_where(path, None, 'data')}: missing group")
        grp = f["data"]
        attrs = {k: grp.attrs[k] for k in grp.attrs}
        if "problem_info" not in attrs:
            raise DatasetError(
                f"{_where(path, None, 'data.attrs[problem_info]')}: missing attribute"
            )
        try:
            problem_info = json.loads(_attr_str(attrs["problem_info"]))
        except json.JSONDecodeError as e:
            raise DatasetError(
                f"{_where(path, None, 'data.attrs[problem_info]')}: not JSON ({e})"
            ) from e
        instr = problem_info.get("language_instruction") if isinstance(problem_info, dict) else None
        if not isinstance(instr, str) or not instr:
            raise DatasetError(
                f"{_where(path, None, 'data.attrs[problem_info]')}: no language_instruction"
            )
        names = sorted(grp.keys(), key=lambda n: _demo_sort_key(path, n))
        if not names:
            raise DatasetError(f"{_where(path, None, 'data')}: no demos")
        demos = []
        for name in names:
            g = grp[name]
            if not isinstance(g, h5py.Group):
                raise DatasetError(f"{_where(path, name)}: expected a group")

            def get(key, g=g):
                obj = g.get(key)
                if obj is None or not isinstance(obj, h5py.Dataset):
                    return None
                return obj.shape, obj.dtype

            present = []
            g.visit(lambda k, g=g: present.append(k) if isinstance(g[k], h5py.Dataset) else None)
            n, hw = _check_demo_meta(path, name, get, present)
            if "num_samples" in g.attrs and int(g.attrs["num_samples"]) != n:
                raise DatasetError(
                    f"{_where(path, name, 'attrs[num_samples]')}: {int(g.attrs['num_samples'])} "
                    f"does not match actions' length {n}"
                )
            demos.append(DemoInfo(name, n, hw, int(g["obs/joint_states"].shape[1])))
        if "num_demos" in attrs and int(attrs["num_demos"]) != len(demos):
            raise DatasetError(
                f"{_where(path, None, 'data.attrs[num_demos]')}: "
                f"{int(attrs['num_demos'])} but the file holds {len(demos)} demos"
            )
        conv = attrs.get("macros_image_convention")
        return TaskFileInfo(
            path=path,
            language_instruction=instr,
            env_name=_attr_str(attrs.get("env_name", problem_info.get("env_name", ""))),
            problem_info=problem_info,
            image_convention=None if conv is None else _attr_str(conv),
            demos=tuple(demos),
            attrs={
                k: (_attr_str(v) if isinstance(v, (bytes, str)) else v) for k, v in attrs.items()
            },
        )


def process_images(
    images: np.ndarray, *, flip: bool = False, image_size: int | tuple[int, int] | None = None
) -> np.ndarray:
    """images: u8[T,H,W,3] -> u8[T,h,w,3]: optional 180° rotation, then resize (cv2.INTER_AREA).

    flip=True undoes real LIBERO's upside-down (OpenGL) storage: a 180° rotation, the same
    `img[::-1, ::-1]` that OpenVLA applies. image_size: int (square) or (h, w).
    """
    if flip:
        images = images[:, ::-1, ::-1]
    if image_size is not None:
        h, w = (image_size, image_size) if isinstance(image_size, int) else tuple(image_size)
        if images.shape[1:3] != (h, w):
            interp = (
                cv2.INTER_AREA
                if h <= images.shape[1] and w <= images.shape[2]
                else cv2.INTER_LINEAR
            )
            out = np.empty((images.shape[0], h, w, 3), np.uint8)
            for i in range(images.shape[0]):
                out[i] = cv2.resize(np.ascontiguousarray(images[i]), (w, h), interpolation=interp)
            images = out
    return np.ascontiguousarray(images)


def read_lowdim(path: str | os.PathLike, demo: str) -> dict[str, np.ndarray]:
    """Reads one demo's low-dimensional arrays (no images), float64, finite-checked.

    Returns {"proprio": f64[T,8] (ee_pos, ee_ori, gripper_states), "actions": f64[T,7],
    "joint_states": f64[T,J]}.
    """
    path = os.fspath(path)
    keys = ("obs/ee_pos", "obs/ee_ori", "obs/gripper_states", "actions", "obs/joint_states")
    with h5py.File(path, "r") as f:
        g = f["data"][demo]
        recorded = _recorded_range(path, f)
        raw = {k: _read(path, demo, k, g[k], ()).astype(np.float64) for k in keys}
    for key, v in raw.items():
        if not np.all(np.isfinite(v)):
            raise DatasetError(f"{_where(path, demo, key)}: non-finite values")
        _check_range(path, demo, key, v, recorded)
    return {
        "proprio": np.concatenate(
            [raw["obs/ee_pos"], raw["obs/ee_ori"], raw["obs/gripper_states"]], axis=1
        ),
        "actions": raw["actions"],
        "joint_states": raw["obs/joint_states"],
    }


def read_images(
    path: str | os.PathLike,
    demo: str,
    *,
    flip: bool = False,
    image_size: int | tuple[int, int] | None = None,
) -> dict[str, np.ndarray]:
    """Reads one demo's two image streams -> {"agentview_rgb": u8[T,h,w,3], "eye_in_hand_rgb": ...}."""
    with h5py.File(os.fspath(path), "r") as f:
        g = f["data"][demo]["obs"]
        return {
            k: process_images(_read(path, demo, f"obs/{k}", g[k]), flip=flip, image_size=image_size)
            for k in IMAGE_KEYS
        }


def read_image_rows(
    path: str | os.PathLike,
    demo: str,
    rows: np.ndarray,
    *,
    flip: bool = False,
    image_size: int | tuple[int, int] | None = None,
) -> dict[str, np.ndarray]:
    """Frames `rows` (sorted, unique) of one demo's two image streams -> {key: u8[len(rows),h,w,3]}.

    Reads only the HDF5 chunks that hold those frames (random access for `LiberoDataset.get_batch`
    in stream mode)."""
    rows = np.asarray(rows, np.int64)
    out = {}
    with h5py.File(os.fspath(path), "r") as f:
        g = f["data"][demo]["obs"]
        for k in IMAGE_KEYS:
            ds = g[k]
            # h5py's fancy indexing costs ~ms per call; a few single-frame reads or one
            # contiguous slice is 10-100x cheaper.
            if len(rows) <= 8:
                imgs = np.stack([_read(path, demo, f"obs/{k}", ds, int(r)) for r in rows])
            else:
                lo = int(rows.min())
                imgs = _read(path, demo, f"obs/{k}", ds, slice(lo, int(rows.max()) + 1))[rows - lo]
            out[k] = process_images(imgs, flip=flip, image_size=image_size)
    return out


def read_demo(
    path: str | os.PathLike,
    demo: str | int,
    *,
    flip: bool = False,
    image_size: int | tuple[int, int] | None = None,
) -> dict[str, np.ndarray]:
    """Reads one demo fully (after validating the file): file keys -> arrays (images processed)."""
    info = inspect_task_file(path)
    name = demo if isinstance(demo, str) else f"demo_{demo}"
    if name not in {d.name for d in info.demos}:
        raise DatasetError(
            f"{_where(path, name)}: no such demo "
            f"(file has {', '.join(d.name for d in info.demos[:5])}"
            f"{', ...' if len(info.demos) > 5 else ''})"
        )
    with h5py.File(os.fspath(path), "r") as f:
        g = f["data"][name]
        out = {}
        for key in (*(f"obs/{k}" for k in LOWDIM_OBS_KEYS), *DEMO_KEYS, *OPTIONAL_DEMO_KEYS):
            if key in g:
                out[key] = _read(path, name, key, g[key])
        for key in IMAGE_KEYS:
            out[f"obs/{key}"] = process_images(
                _read(path, name, f"obs/{key}", g[f"obs/{key}"]), flip=flip, image_size=image_size
            )
    return out


def iter_demos(path: str | os.PathLike, **kw) -> Iterator[tuple[str, dict[str, np.ndarray]]]:
    """Yields (demo name, demo dict) in demo order (demo_0, demo_1, ..., demo_10, ...)."""
    for d in inspect_task_file(path).demos:
        yield d.name, read_demo(path, d.name, **kw)


def list_task_files(root: str | os.PathLike) -> list[str]:
    """Sorted `*.hdf5` files under a directory (temporaries `.*.tmp` are never listed)."""
    root = os.fspath(root)
    if os.path.isfile(root):
        return [root]
    if not os.path.isdir(root):
        raise FileNotFoundError(f"{root}: dataset directory not found")
    files = sorted(
        os.path.join(root, n)
        for n in os.listdir(root)
        if n.endswith(".hdf5") and not n.startswith(".")
    )
    if not files:
        raise FileNotFoundError(f"{root}: no .hdf5 task files")
    return files
