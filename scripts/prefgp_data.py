"""Writes the preference-GP comparison data of shared/prefgp/tests/data (issue 18), once.

    python3 scripts/prefgp_data.py shared/prefgp/tests/data

300 outcomes o ~ U[0, 1)^3 and 300 noisy pairwise answers, numpy's default_rng(18); the
utility and the oracle are the ones of shared/prefgp/benches/prefgp.rs:

    u(o) = 3 sin(2 o0) + 4 o1^2 - 5 (o2 - 0.4)^2 + 2 o0 o1
    pair (a, b), a != b uniform; a wins iff u(o_a) + e_a > u(o_b) + e_b, e ~ N(0, 1)

Numbers are written with 17 significant digits (every reader sees the same doubles).
Needs numpy only.
"""

import sys

import numpy as np


def utility(o):
    return 3 * np.sin(2 * o[:, 0]) + 4 * o[:, 1] ** 2 - 5 * (o[:, 2] - 0.4) ** 2 + 2 * o[:, 0] * o[:, 1]


def main():
    out = sys.argv[1]
    n, m = 300, 300
    rng = np.random.default_rng(18)
    o = rng.random((n, 3))
    u = utility(o)
    pairs = []
    for _ in range(m):
        a = int(rng.integers(n))
        b = int(rng.integers(n - 1))
        if b >= a:
            b += 1
        ea, eb = rng.standard_normal(2)
        pairs.append((a, b) if u[a] + ea > u[b] + eb else (b, a))
    with open(f"{out}/outcomes_300.csv", "w") as f:
        f.write("o_0,o_1,o_2\n")
        for row in o:
            f.write(",".join(f"{v:.17g}" for v in row) + "\n")
    with open(f"{out}/utility_300.csv", "w") as f:
        f.write("u\n")
        for v in u:
            f.write(f"{v:.17g}\n")
    with open(f"{out}/preferences_300.csv", "w") as f:
        f.write("winner,loser\n")
        for w, l in pairs:
            f.write(f"{w},{l}\n")


if __name__ == "__main__":
    main()
