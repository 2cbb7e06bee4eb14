"""Golden vectors for a PyTorch LEEVLA (SPEC §8; docs/golden_format.md, docs/parity.md).

    python -m leevla_jax.reference export DIR [--suites losses,grads,model]
    python -m leevla_jax.reference check DIR --impl MODULE [--suites ...]

`export` writes the loss golden vectors (DIR/manifest.json + .npz), their gradients
(DIR/grads/) and the tiny-scale model's weights, inputs and per-module outputs (DIR/model/).
`check` runs an implementation given as an importable module name or a path to a .py file /
package folder on the stored inputs and prints one row per output; exit status 1 on any failure.
"""

from __future__ import annotations

import argparse
import sys

SUITES = ("losses", "grads", "model")


def _suites(text: str) -> tuple[str, ...]:
    names = tuple(s for s in text.split(",") if s)
    bad = [s for s in names if s not in SUITES]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"unknown suite(s) {bad}; valid: {','.join(SUITES)}")
    return names


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m leevla_jax.reference")
    sub = parser.add_subparsers(dest="command", required=True)
    export = sub.add_parser("export", help="write the golden vectors")
    export.add_argument("directory")
    export.add_argument(
        "--suites",
        type=_suites,
        default=SUITES,
        help="comma-separated subset of " + ",".join(SUITES),
    )
    check = sub.add_parser("check", help="check an implementation against the golden vectors")
    check.add_argument("directory")
    check.add_argument(
        "--impl",
        required=True,
        help="importable module name, or path to a .py file or package folder",
    )
    check.add_argument(
        "--suites",
        type=_suites,
        default=SUITES,
        help="comma-separated subset of " + ",".join(SUITES),
    )
    args = parser.parse_args(argv)

    if args.command == "check":
        from leevla_jax.reference import check as check_mod

        return check_mod.main(args.directory, args.impl, args.suites)

    if "losses" in args.suites:
        from leevla_jax.reference import golden_losses

        manifest = golden_losses.export(args.directory)
        print(f"losses: wrote {len(manifest['cases'])} cases to {args.directory}")
    if "grads" in args.suites:
        from leevla_jax.reference import golden_grads

        manifest = golden_grads.export(args.directory)
        print(f"grads: wrote {len(manifest['cases'])} cases to {args.directory}/grads")
    if "model" in args.suites:
        from leevla_jax.reference import golden_model

        manifest = golden_model.export(args.directory)
        print(f"model: wrote {len(manifest['items'])} items to {args.directory}/model")
    return 0


if __name__ == "__main__":
    sys.exit(main())
