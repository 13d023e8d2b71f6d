"""Preference GP against BoTorch's PairwiseGP on the data of shared/prefgp/tests/data (issue 18).

Run through scripts/prefgp_compare.sh, which makes the virtual environment, builds our
`prefgp_fit` example in release and pins every library to one thread. Each round runs the two
sides one after the other (BoTorch, ours, BoTorch, ours, ...: A B A B) on the same files
(300 outcomes in 3-D, 300 noisy preferences; the README there says how they were made):

* BoTorch: PairwiseGP(X, comparisons) with its default kernel and priors, hyper-parameters by
  fit_gpytorch_mll(PairwiseLaplaceMarginalLogLikelihood); float64, torch.set_num_threads(1);
  the fit time is the wall-clock time of model construction + fit_gpytorch_mll (the model's
  constructor already computes the first Laplace MAP);
* ours: the `prefgp_fit` example (HyperOptions::default(), 2 starts); the fit time is the one it
  prints (model construction is not timed: adding 300 outcomes and preferences is O(N)).

CPU seconds (less disturbed than wall clock on a loaded machine): BoTorch, time.process_time()
around the same span; ours, the whole child process (resource.getrusage, so CSV parsing and the
predictions are included: an overestimate of ours).

Quality: Kendall's tau-a between the posterior mean at the 300 outcomes and the true utility
(utility_300.csv), the figure the benchmark shared/prefgp/benches/prefgp.rs prints.
Prints a Markdown table (ranges over rounds).
"""

import argparse
import subprocess
import sys
import time
import warnings

import numpy as np

from compare_common import child_cpu, span


def kendall_tau_a(a, b):
    da = np.sign(a[:, None] - a[None, :])
    db = np.sign(b[:, None] - b[None, :])
    n = len(a)
    return float(np.triu(da * db, 1).sum() / (n * (n - 1) / 2))


def botorch_side(outcomes, prefs, utility):
    import torch
    from botorch.fit import fit_gpytorch_mll
    from botorch.models.pairwise_gp import PairwiseGP, PairwiseLaplaceMarginalLogLikelihood

    X = torch.tensor(outcomes, dtype=torch.float64)
    comps = torch.tensor(prefs, dtype=torch.long)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0, c0 = time.perf_counter(), time.process_time()
        model = PairwiseGP(X, comps)
        mll = PairwiseLaplaceMarginalLogLikelihood(model.likelihood, model)
        fit_gpytorch_mll(mll)
        fit_s, cpu_s = time.perf_counter() - t0, time.process_time() - c0
        model.eval()
        with torch.no_grad():
            mean = model.posterior(X).mean.squeeze(-1).numpy()
    return {"fit": fit_s, "cpu": cpu_s, "tau": kendall_tau_a(mean, utility)}


def ours_side(binary, outcomes_path, prefs_path, utility):
    c0 = child_cpu()
    out = subprocess.run([binary, outcomes_path, prefs_path, outcomes_path], check=True, capture_output=True, text=True).stdout
    cpu_s = child_cpu() - c0
    fit_s, rows = None, []
    for line in out.splitlines():
        if line.startswith("# fit seconds"):
            fit_s = float(line.split()[-1])
        elif rows or line.endswith(",mean,std"):
            rows.append(line)
    mean = np.array([float(r.split(",")[-2]) for r in rows[1:]])
    return {"fit": fit_s, "cpu": cpu_s, "tau": kendall_tau_a(mean, utility)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ours", required=True, help="path of the release prefgp_fit example")
    ap.add_argument("--data", required=True, help="directory with outcomes_300.csv, preferences_300.csv, utility_300.csv")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    import botorch
    import torch

    torch.set_num_threads(1)
    op, pp = f"{args.data}/outcomes_300.csv", f"{args.data}/preferences_300.csv"
    outcomes = np.loadtxt(op, delimiter=",", skiprows=1)
    prefs = np.loadtxt(pp, delimiter=",", skiprows=1, dtype=np.int64)
    utility = np.loadtxt(f"{args.data}/utility_300.csv", skiprows=1)
    bo, us = [], []
    for r in range(args.rounds):
        b = botorch_side(outcomes, prefs, utility)
        print(f"# round {r + 1} botorch: {b}", file=sys.stderr, flush=True)
        o = ours_side(args.ours, op, pp, utility)
        print(f"# round {r + 1} ours:    {o}", file=sys.stderr, flush=True)
        bo.append(b)
        us.append(o)
    ratios = [a["fit"] / b["fit"] for a, b in zip(bo, us)]
    cpu_ratios = [a["cpu"] / b["cpu"] for a, b in zip(bo, us)]
    print(f"BoTorch {botorch.__version__}, torch {torch.__version__}; {args.rounds} rounds A B A B; one thread\n")
    print("| problem | BoTorch fit (CPU) | BoTorch Kendall τ | ours fit (CPU) | ours Kendall τ | ratio BoTorch/ours wall (CPU) |")
    print("|---|---|---|---|---|---|")
    print(
        f"| preference GP with hyper-parameters, 300 outcomes / 300 preferences "
        f"| {span([b['fit'] for b in bo], lambda v: f'{v:.2f} s')} ({span([b['cpu'] for b in bo], lambda v: f'{v:.2f} s')}) "
        f"| {span([b['tau'] for b in bo], lambda v: f'{v:.3f}')} "
        f"| {span([o['fit'] * 1e3 for o in us], lambda v: f'{v:.0f} ms')} ({span([o['cpu'] * 1e3 for o in us], lambda v: f'{v:.0f} ms')}) "
        f"| {span([o['tau'] for o in us], lambda v: f'{v:.3f}')} "
        f"| {span(ratios, lambda v: f'{v:.1f}×')} ({span(cpu_ratios, lambda v: f'{v:.1f}×')}) |"
    )


if __name__ == "__main__":
    main()
