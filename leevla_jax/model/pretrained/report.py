"""Load bookkeeping: the rules that turn HF tensors into our parameters, the error that lists
every problem at once, and the report of what was loaded / newly initialized / skipped."""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np
from leevla_jax import fileio

Path = tuple[str, ...]


class PretrainedLoadError(ValueError):
    """Everything wrong with one or more model directories, listed in one message."""

    def __init__(self, problems: list[str]):
        self.problems = list(problems)
        super().__init__("cannot load the pretrained weights:\n  - " + "\n  - ".join(problems))


@dataclasses.dataclass(frozen=True)
class Rule:
    """HF tensors `sources` -> our parameters: fn(*arrays) -> {our path: array}."""

    sources: tuple[str, ...]
    fn: Callable[..., dict]


@dataclasses.dataclass(frozen=True)
class Mapping:
    """What one model directory contributes: its rules, the HF tensors it deliberately does not
    use (name -> reason; matched by exact name) and the prefix of our parameter tree it fills
    completely (every leaf below it must come from a rule)."""

    directory: str
    kind: str  # e.g. "qwen2 backbone", "dinov2 tower 0"
    rules: tuple[Rule, ...]
    skipped: dict  # HF name -> reason
    covers: tuple[Path, ...]
    rename: dict  # actual file name -> the name the rules use (legacy / prefix forms)


def path_str(path: Path) -> str:
    return "/".join(path)


@dataclasses.dataclass
class LoadReport:
    """loaded: our parameter path -> the HF tensor(s) it came from; new: parameters left at their
    fresh initialization (modules the pretrained models do not have); skipped: HF tensor -> why
    it is not used; config: notes on how the model config was derived."""

    loaded: dict = dataclasses.field(default_factory=dict)
    new: list = dataclasses.field(default_factory=list)
    skipped: dict = dataclasses.field(default_factory=dict)
    notes: list = dataclasses.field(default_factory=list)

    def count(self, params) -> dict:
        """Parameter counts of loaded vs new leaves of the tree `params`."""
        import jax

        flat = {
            path_str(tuple(getattr(k, "key", str(k)) for k in p)): int(np.prod(v.shape))
            for p, v in jax.tree_util.tree_leaves_with_path(params)
        }
        return {
            "loaded": sum(flat[k] for k in self.loaded if k in flat),
            "new": sum(flat[k] for k in self.new if k in flat),
        }

    def summary(self) -> str:
        tops_new = sorted({k.split("/")[0] for k in self.new})
        lines = [
            f"loaded {len(self.loaded)} parameter arrays, {len(self.new)} newly initialized "
            f"(in {tops_new}), {len(self.skipped)} checkpoint tensors not used"
        ]
        lines += [f"  note: {n}" for n in self.notes]
        reasons: dict[str, int] = {}
        for r in self.skipped.values():
            reasons[r] = reasons.get(r, 0) + 1
        lines += [f"  skipped {n} x: {r}" for r, n in sorted(reasons.items())]
        return "\n".join(lines)

    def to_dict(self) -> dict:
        return {
            "loaded": self.loaded,
            "new": sorted(self.new),
            "skipped": self.skipped,
            "notes": self.notes,
        }

    def save(self, path: str) -> None:
        fileio.write_json(path, self.to_dict())
