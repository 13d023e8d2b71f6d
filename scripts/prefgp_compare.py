"""Preference GP against BoTorch's PairwiseGP on the data of shared/prefgp/tests/data (issue 18).

Run through scripts/prefgp_compare.sh, which makes the virtual environment, builds our
`prefgp_fit` example in release and pins every library to one thread. Each round runs the two
sides one after the other (BoTorch, ours, BoTorch, ours, ...: A B A B) on the same files
(300 outcomes in 3-D, 300 noisy preferences; the README there says how they were made):

* BoTorch: PairwiseGP(X, comparisons) with its default kernel and priors, hyper-parameters by
  fit_gpytorch_mll(PairwiseLaplaceMarginalLogLikelihood); float64, torch.set_num_threads(1);
  the fit time is the wall-clock time of model construction + fit_gpytorch_mll (the model's
  constructor already computes the first Laplace MAP);
* ours: the `prefgp_fit` example in three settings, each run once per round right after
  BoTorch's run: `default` (HyperOptions::default(), 2 starts: what the outcome model uses),
  `fast` (--fast: HyperOptions::fast(), same 2 starts) and `fast, 1 start` (--fast
  --restarts 0: one start, as fit_gpytorch_mll runs one), and two with BoTorch's own
  length-scale prior (--botorch-prior: Gamma(2.4, 2.7) on every length-scale, MAP-II as
  fit_gpytorch_mll; `fast, BoTorch's prior, 1 start` and `default, BoTorch's prior, 2
  starts`); the fit time is the one it prints
  (model construction is not timed: adding 300 outcomes and preferences is O(N)).

CPU seconds (less disturbed than wall clock on a loaded machine): BoTorch, time.process_time()
around the same span; ours, the CPU time of the fitting thread over the same span as the wall
clock (the example prints it; the whole child process's CPU, which adds CSV parsing and the
300 predictions, goes to stderr).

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

from compare_common import child_cpu, ratio_cell, span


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
        ls = model.covar_module.base_kernel.lengthscale.detach().numpy().ravel()
        os_ = float(model.covar_module.outputscale.detach())
    return {"fit": fit_s, "cpu": cpu_s, "tau": kendall_tau_a(mean, utility), "lengthscales": [round(float(v), 4) for v in ls], "outputscale": round(os_, 3)}


VARIANTS = [
    ("default, 2 starts", []),
    ("fast, 2 starts", ["--fast"]),
    ("fast, 1 start", ["--fast", "--restarts", "0"]),
    ("fast, BoTorch's prior, 1 start", ["--fast", "--botorch-prior", "--restarts", "0"]),
    ("default, BoTorch's prior, 2 starts", ["--botorch-prior"]),
]


def ours_side(binary, flags, outcomes_path, prefs_path, utility):
    c0 = child_cpu()
    out = subprocess.run([binary, *flags, outcomes_path, prefs_path, outcomes_path], check=True, capture_output=True, text=True).stdout
    process_cpu = child_cpu() - c0
    info, rows = {}, []
    for line in out.splitlines():
        if line.startswith("# fit seconds"):
            info["fit"] = float(line.split()[-1])
        elif line.startswith("# fit cpu seconds"):
            info["cpu"] = float(line.split()[-1])
        elif line.startswith("# log_evidence"):
            w = line.split()
            info["log_evidence"] = float(w[2])
            info["evaluations"] = int(w[4])
        elif rows or line.endswith(",mean,std"):
            rows.append(line)
    info.setdefault("cpu", process_cpu)
    mean = np.array([float(r.split(",")[-2]) for r in rows[1:]])
    return {**info, "process_cpu": process_cpu, "tau": kendall_tau_a(mean, utility)}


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
    bo, us = [], {name: [] for name, _ in VARIANTS}
    for r in range(args.rounds):
        b = botorch_side(outcomes, prefs, utility)
        print(f"# round {r + 1} botorch: {b}", file=sys.stderr, flush=True)
        bo.append(b)
        for name, flags in VARIANTS:
            o = ours_side(args.ours, flags, op, pp, utility)
            print(f"# round {r + 1} ours ({name}): {o}", file=sys.stderr, flush=True)
            us[name].append(o)
    print(f"BoTorch {botorch.__version__}, torch {torch.__version__}; {args.rounds} rounds A B A B; one thread; 300 outcomes / 300 preferences\n")
    print(
        f"BoTorch PairwiseGP: fit {span([b['fit'] for b in bo], lambda v: f'{v:.2f} s')} "
        f"(CPU {span([b['cpu'] for b in bo], lambda v: f'{v:.2f} s')}), Kendall τ {span([b['tau'] for b in bo], lambda v: f'{v:.4f}')}\n"
    )
    print("| ours | fit (CPU) | evaluations | log evidence | Kendall τ | ratio BoTorch/ours wall (CPU) |")
    print("|---|---|---|---|---|---|")
    for name, _ in VARIANTS:
        runs = us[name]
        print(
            f"| {name} "
            f"| {span([o['fit'] * 1e3 for o in runs], lambda v: f'{v:.0f} ms')} ({span([o['cpu'] * 1e3 for o in runs], lambda v: f'{v:.0f} ms')}) "
            f"| {span([o['evaluations'] for o in runs], str)} "
            f"| {span([o['log_evidence'] for o in runs], lambda v: f'{v:.4f}')} "
            f"| {span([o['tau'] for o in runs], lambda v: f'{v:.4f}')} "
            f"| {ratio_cell(bo, runs)} |"
        )


if __name__ == "__main__":
    main()
