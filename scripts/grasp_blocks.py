#!/usr/bin/env python3
"""Success and correct grasp type per 50-rollout block of learning rollouts, mean ± sample std
(n − 1) over the seeds, and the own-type failures of rollouts 201–250 per object.

    scripts/grasp_blocks.py SWEEP_DIR/CONFIG [SWEEP_DIR/CONFIG2 ...]

Each argument holds one run per seed (SEED/episodes.csv, as `supervisor sweep` writes them); every
run must have 250 learning rollouts. Prints one markdown row per argument and measure
(`| DIR | 1–50 | … | 201–250 | all 250 |`), then the per-seed values of 201–250.
"""
import csv
import os
import statistics as st
import sys

BLOCK, BLOCKS = 50, 5
NAMES = ["small box", "small cylinder", "flat block", "large box", "large cylinder", "ball", "bottle", "slim bottle", "can"]


def cell(v):
    return f"{st.mean(v):.1f} ± {st.stdev(v):.1f}" if len(v) > 1 else f"{v[0]:.1f}"


def main(dirs):
    for d in dirs:
        seeds = sorted((s for s in os.listdir(d) if os.path.exists(os.path.join(d, s, "episodes.csv"))), key=int)
        per = {"success": [], "correct_option": []}
        late_fail = {}
        for s in seeds:
            with open(os.path.join(d, s, "episodes.csv")) as f:
                rows = [r for r in csv.DictReader(f) if r["phase"] == "learning"]
            if len(rows) != BLOCK * BLOCKS:
                sys.exit(f"{d}/{s}: {len(rows)} learning rollouts, expected {BLOCK * BLOCKS}")
            for k in per:
                per[k].append([100 * sum(float(r[k]) for r in rows[b * BLOCK:(b + 1) * BLOCK]) / BLOCK for b in range(BLOCKS)])
            for r in rows[(BLOCKS - 1) * BLOCK:]:
                if r["correct_option"] == "1":
                    o = NAMES[int(r["object"])]
                    n, fails = late_fail.get(o, (0, 0))
                    late_fail[o] = (n + 1, fails + (r["success"] != "1"))
        print(f"{d} (seeds {','.join(seeds)})")
        for k, m in per.items():
            blocks = [cell([x[b] for x in m]) for b in range(BLOCKS)]
            print(f"| {k} | " + " | ".join(blocks) + f" | {cell([st.mean(x) for x in m])} |")
            print(f"  per seed 201–250: " + "/".join(f"{x[-1]:.0f}" for x in m))
        print("  own-type failures 201–250: " + ", ".join(f"{o} {f}/{n}" for o, (n, f) in sorted(late_fail.items()) if f))


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    main(sys.argv[1:])
