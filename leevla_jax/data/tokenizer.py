"""Byte-level instruction tokenizer Ψ for the from-scratch scales (SPEC §3).

Token ids: 0 is padding, a UTF-8 byte b maps to b + 1, so the vocabulary has 257 entries.
Instructions longer than `max_len` bytes are rejected (never silently truncated): pick
`max_len` from the longest instruction of the suites you train on.
"""

from __future__ import annotations

import numpy as np

PAD_ID = 0
VOCAB_SIZE = 257


def pad_ids(ids, max_len: int, text: str, unit: str = "tokens") -> tuple[np.ndarray, np.ndarray]:
    """Token ids of `text` -> (ids int32[max_len] zero-padded, mask bool[max_len]); an
    instruction longer than max_len is rejected, never truncated."""
    if len(ids) > max_len:
        raise ValueError(
            f"instruction {text!r} is {len(ids)} {unit}, longer than max_len={max_len}"
        )
    out = np.zeros(max_len, np.int32)
    out[: len(ids)] = ids
    mask = np.zeros(max_len, bool)
    mask[: len(ids)] = True
    return out, mask


def encode(text: str, max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Encode one instruction. Returns (ids int32[max_len], mask bool[max_len])."""
    if not isinstance(text, str):
        raise TypeError(f"instruction must be str, got {type(text).__name__}")
    raw = text.encode("utf-8")
    return pad_ids(np.frombuffer(raw, np.uint8).astype(np.int32) + 1, max_len, text, "bytes")


class ByteTokenizer:
    """`encode` / `ids` / `max_len` as an object, the interface the pretrained backbones'
    `HFTokenizer` (leevla_jax/model/pretrained/tokenizer.py) shares, so the policy and the
    evaluator take either."""

    vocab_size = VOCAB_SIZE

    def ids(self, text: str) -> list[int]:
        if not isinstance(text, str):
            raise TypeError(f"instruction must be str, got {type(text).__name__}")
        return [b + 1 for b in text.encode("utf-8")]

    def encode(self, text: str, max_len: int) -> tuple[np.ndarray, np.ndarray]:
        return encode(text, max_len)

    def max_len(self, texts) -> int:
        return max(len(self.ids(t)) for t in texts)


def padded_table(tok, texts, multiple: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """All `texts` with one padded length, the longest rounded up to a multiple of `multiple`
    (limits recompilations; the backbone's outputs do not depend on the amount of padding).
    Returns (ids i32[len(texts), M], mask bool[len(texts), M])."""
    m = max(multiple, -(-tok.max_len(texts) // multiple) * multiple)
    pairs = [tok.encode(t, m) for t in texts]
    return np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs])


def decode(ids: np.ndarray) -> str:
    """Inverse of `encode` (padding dropped)."""
    ids = np.asarray(ids)
    return bytes((ids[ids != PAD_ID] - 1).astype(np.uint8).tolist()).decode("utf-8")
