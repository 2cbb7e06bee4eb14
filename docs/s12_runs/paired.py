"""Paired comparison of two evaluations of the same episodes (same suite, seeds, episode
indices): per-episode outcomes -> difference, its paired s.e., and McNemar's exact p."""

import json, sys
import numpy as np
from scipy.stats import binomtest


def outcomes(path):
    r = json.load(open(path))["suites"]["goal"]["tasks"]
    return {t: np.asarray(v["outcomes"]).ravel() for t, v in r.items()}


a, b = outcomes(sys.argv[1]), outcomes(sys.argv[2])
x = np.concatenate([a[t] for t in a])
y = np.concatenate([b[t] for t in a])
d = x.astype(float) - y
n01, n10 = int(((x == 0) & (y == 1)).sum()), int(((x == 1) & (y == 0)).sum())
p = binomtest(n10, n10 + n01).pvalue if n10 + n01 else 1.0
print(
    f"A {x.mean():.3f}  B {y.mean():.3f}  A-B {d.mean():+.3f} ± {d.std(ddof=1) / np.sqrt(len(d)):.3f} (paired s.e., {len(d)} episodes); "
    f"A only {n10}, B only {n01}; McNemar exact p = {p:.3f}"
)
