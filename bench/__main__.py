"""`python -m bench`: every benchmark -> docs/BENCHMARKS.md (see bench/run_all.py)."""

from bench.run_all import main

main()
