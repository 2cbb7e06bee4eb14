"""`python -m leevla_jax.reference export DIR`: write the golden vectors (docs/golden_format.md)."""

from __future__ import annotations

import argparse
import sys

from leevla_jax.reference import golden_losses


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m leevla_jax.reference")
    sub = parser.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write golden vectors of every public loss function")
    export.add_argument("directory")
    args = parser.parse_args(argv)
    manifest = golden_losses.export(args.directory)
    print(f"wrote {len(manifest['cases'])} cases to {args.directory}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
