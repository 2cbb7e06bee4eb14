"""Evaluate a trained LEEVLA policy in closed loop: `python eval.py --checkpoint RUN_DIR`."""

import sys


def main() -> int:
    print("eval.py: not yet implemented (issue: batched closed-loop evaluation)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
