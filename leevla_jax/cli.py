"""Typed command lines (tyro) whose bad flags are one-line errors.

tyro reports a value of the wrong type, an unknown flag, a bad choice or a config's own
`__post_init__` check as a boxed, multi-line message on stderr and `SystemExit(2)`. `parse`
captures that message, flattens the box's first section (the error itself) to one line and
raises `UsageError` with it, so train.py / eval.py print it as their other one-line errors
(exit code 2, docs/TRAINING.md). `--help` is untouched (stdout, exit code 0).
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import sys
from collections.abc import Callable
from typing import Any

import tyro

_RULE = set("─-╭╮╰╯")  # rules and box corners (UTF-8 or ASCII)
_ANSI = re.compile(r"\x1b\[[0-9;]*m")


class UsageError(ValueError):
    """A bad flag, config or input file: the command prints it as one line and exits with 2."""


def flatten_box(text: str) -> str:
    """tyro's boxed error -> one line. The box (UTF-8 lines, or ASCII when stdout is not
    UTF-8) is a title line, then sections separated by rules: the first is the error; a
    "Perhaps you meant:" section adds its first suggestion."""
    lines = _ANSI.sub("", text).strip("\n").splitlines()
    if not lines:
        return "bad command line"
    sections: list[list[str]] = [[]]
    for line in lines[1:]:  # lines[0]: the title (in the top border)
        inner = line.strip().removeprefix("│").removesuffix("│").strip()
        if inner and set(inner) <= _RULE:
            sections.append([])
        elif inner:
            sections[-1].append(inner)
    sections = [x for x in sections if x]
    first = sections[0] if sections else []
    if first and first[0].startswith("Missing from"):  # required flags: their names
        message = "missing " + ", ".join(x for x in first if x.startswith("-")) + " (required)"
    else:
        message = " ".join(first) or lines[0].strip(" " + "".join(_RULE))
    for section in sections[1:]:
        if len(section) > 1 and section[0].startswith("Perhaps you meant"):
            message += f" (perhaps you meant {section[1]})"
            break
    return message


@contextlib.contextmanager
def _wide_terminal():
    """No line wrapping inside tyro's error box (it wraps at the terminal's COLUMNS; not for
    --help, which is meant to wrap)."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "10000"
    try:
        yield
    finally:
        if old is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = old


def parse(
    f: Callable[..., Any] | type,
    argv: list[str],
    *,
    default: Any = None,
    prog: str,
    description: str | None = None,
) -> Any:
    """tyro.cli(f, args=argv, default=default) with a bad command line raised as UsageError
    (one line). `--help` prints and exits (code 0) as tyro does."""
    err = io.StringIO()
    kwargs = {} if default is None else {"default": default}
    wide = _wide_terminal() if not {"-h", "--help"} & set(argv) else contextlib.nullcontext()
    try:
        with wide, contextlib.redirect_stderr(err):
            out = tyro.cli(f, args=argv, prog=prog, description=description, **kwargs)
    except SystemExit as e:
        if e.code in (0, None):
            raise
        raise UsageError(flatten_box(err.getvalue())) from None
    if err.getvalue():  # warnings of a successful parse: pass them on
        sys.stderr.write(err.getvalue())
    return out
