"""Train LEEVLA: `python train.py --scale mini` (see README)."""

import sys


def main() -> int:
    print("train.py: not yet implemented (issue: the LEEVLA model and train.py)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
