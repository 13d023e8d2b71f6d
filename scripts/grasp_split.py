#!/usr/bin/env python3
"""The upper level's choice of grasp type, split by the two terms of its score (Eq. 18:
score = E[CGP-UCB] + γ·d_ICP), from the grasp columns of episodes.csv (shared/record,
`score, gp_term, icp_term, icp_option, icp_margin, icp_term_correct`).

    scripts/grasp_split.py SWEEP_DIR/CONFIG [SWEEP_DIR/CONFIG2 ...]

Each argument holds one run per seed (SEED/episodes.csv, as `supervisor sweep` writes them).
Per 50-rollout block of learning rollouts, mean over the seeds (± std where given):
- correct: the chosen type is the object's own;
- prior right: the ICP prior's own pick (the type of the highest d_ICP) is the object's type;
- outvoted: the prior was right but the GP term chose another type (per 50 rollouts), and
  how many of those lifted the object; wrong prior: the prior itself was wrong (per 50);
- wrong-type lifts: wrong-type choices that lifted the object (per 50);
- margin: mean γ·(max d_ICP − d_ICP chosen) of the outvoted choices (what the GP term made up);
- gp: mean (and std over the block) of the chosen GP term; σ part = gp_term − µ.
Then per object over all learning rollouts of all seeds: how often its own type was chosen and
how often each choice lifted it (own type vs another), which tells whether "correct type" and
"success" pull apart.
"""
import csv
import math
import os
import statistics
import sys

BLOCK = 50


def rows_of(path):
    with open(path) as f:
        return [r for r in csv.DictReader(f) if r["phase"] == "learning"]


def lifted(r):
    return float(r["success"]) > 0.5


def prior_right(r):
    """The correct type's best ICP term is the best of all candidates."""
    return float(r["icp_term_correct"]) >= float(r["icp_term"]) + float(r["icp_margin"]) - 1e-9


def block_figures(rows):
    n = len(rows)
    f = dict(correct=0, prior_right=0, outvoted=0, outvoted_lift=0, wrong_prior=0, wrong_lift=0)
    margins, gps, sigmas = [], [], []
    for r in rows:
        ok, pr, lift = r["correct_option"] == "1", prior_right(r), lifted(r)
        f["correct"] += ok
        f["prior_right"] += pr
        if not ok and pr:
            f["outvoted"] += 1
            f["outvoted_lift"] += lift
            margins.append(float(r["icp_margin"]))
        if not ok and not pr:
            f["wrong_prior"] += 1
        if not ok:
            f["wrong_lift"] += lift
        gps.append(float(r["gp_term"]))
        sigmas.append(float(r["gp_term"]) - float(r["predicted_mean"]))
    out = {k: (100 * v / n if k in ("correct", "prior_right") else v * BLOCK / n) for k, v in f.items()}
    out.update(margin=statistics.mean(margins) if margins else math.nan, gp_mean=statistics.mean(gps), gp_std=statistics.pstdev(gps), sigma=statistics.mean(sigmas))
    return out


def fmt(values, digits=1, std=False):
    vals = [v for v in values if not math.isnan(v)]
    if not vals:
        return "–"
    m = statistics.mean(vals)
    if std and len(vals) > 1:
        return f"{m:.{digits}f} ± {statistics.stdev(vals):.{digits}f}"
    return f"{m:.{digits}f}"


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for d in sys.argv[1:]:
        seeds = sorted((s for s in os.listdir(d) if os.path.isfile(os.path.join(d, s, "episodes.csv"))), key=int)
        runs = [rows_of(os.path.join(d, s, "episodes.csv")) for s in seeds]
        print(f"\n{d} (seeds {','.join(seeds)})\n")
        print("| rollouts | correct % | prior right % | outvoted /50 (lifted) | wrong prior /50 | wrong-type lifts /50 | margin γΔd | gp term (std) | σ part |")
        print("|---|---|---|---|---|---|---|---|---|")
        for b in range(min(len(r) for r in runs) // BLOCK):
            f = [block_figures(r[b * BLOCK:(b + 1) * BLOCK]) for r in runs]
            c = {k: [x[k] for x in f] for k in f[0]}
            print(f"| {b * BLOCK + 1}–{(b + 1) * BLOCK} | {fmt(c['correct'], std=True)} | {fmt(c['prior_right'], std=True)} | {fmt(c['outvoted'])} ({fmt(c['outvoted_lift'])}) | "
                  f"{fmt(c['wrong_prior'])} | {fmt(c['wrong_lift'])} | {fmt(c['margin'], 2)} | {fmt(c['gp_mean'], 2)} ({fmt(c['gp_std'], 2)}) | {fmt(c['sigma'], 3)} |")
        print("\n| object | rollouts | own type chosen % | prior right % | lifted with own type | lifted with another type |")
        print("|---|---|---|---|---|---|")
        by_object = {}
        for r in (x for run in runs for x in run):
            a = by_object.setdefault(int(float(r["object"])), [0, 0, 0, 0, 0, 0])
            own, lift = r["correct_option"] == "1", lifted(r)
            a[0] += 1
            a[1 if own else 3] += 1
            a[2 if own else 4] += lift
            a[5] += prior_right(r)
        for o, (n, own, own_lift, other, other_lift, pr) in sorted(by_object.items()):
            print(f"| {o} | {n} | {100 * own / n:.0f} | {100 * pr / n:.0f} | {own_lift}/{own} | {other_lift}/{other} |")


if __name__ == "__main__":
    main()
