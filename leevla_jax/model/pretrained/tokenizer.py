"""The instruction tokenizer Ψ of a pretrained backbone: its `tokenizer.json` through the
`tokenizers` library (SPEC §3), with the interface of `leevla_jax.data.tokenizer.encode`:
`encode(text, max_len) -> (ids i32[max_len], mask bool[max_len])`, padding masked (the pad id
only fills masked slots, the backbone never attends to them), too-long instructions rejected.
Special tokens follow the tokenizer's own post-processor (Llama adds <s>, Qwen2 adds none), as
`AutoTokenizer(...)(text)` does.
"""

from __future__ import annotations

import os

import numpy as np

from leevla_jax.data.tokenizer import pad_ids
from leevla_jax.model.pretrained.hf_dir import TOKENIZER


class HFTokenizer:
    def __init__(self, path: str, vocab_limit: int | None = None):
        from tokenizers import Tokenizer

        path = os.fspath(path)
        file = os.path.join(path, TOKENIZER) if os.path.isdir(path) else path
        if not os.path.isfile(file):
            raise FileNotFoundError(
                f"{path}: no {TOKENIZER} (the backbone's tokenizer is "
                "needed to embed instructions with its vocabulary)"
            )
        try:
            self.tok = Tokenizer.from_file(file)
        except Exception as e:  # tokenizers raises its own Exception type
            raise ValueError(f"{file}: not a readable tokenizer.json: {e}") from e
        self.file = file
        self.vocab_size = self.tok.get_vocab_size(with_added_tokens=True)
        if vocab_limit is not None and self.vocab_size > vocab_limit:
            raise ValueError(
                f"{file}: {self.vocab_size} token ids but the backbone's embedding "
                f"table has {vocab_limit} rows"
            )

    def ids(self, text: str) -> list[int]:
        if not isinstance(text, str):
            raise TypeError(f"instruction must be str, got {type(text).__name__}")
        return self.tok.encode(text).ids

    def encode(self, text: str, max_len: int) -> tuple[np.ndarray, np.ndarray]:
        return pad_ids(self.ids(text), max_len, text)

    def max_len(self, texts) -> int:
        return max(len(self.ids(t)) for t in texts)
