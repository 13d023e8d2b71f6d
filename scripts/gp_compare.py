"""GP regression against scikit-learn on the data of shared/gp/tests/data (issue 18).

Run through scripts/gp_compare.sh, which makes the virtual environment, builds our `gp_fit`
example in release and pins every library to one thread. For each round and each N the two
sides run one after the other (sklearn, ours, sklearn, ours, ...: A B A B), on the same files:

* sklearn: GaussianProcessRegressor(ConstantKernel(1.0) * RBF(ones(22)) + WhiteKernel(),
  n_restarts_optimizer=2, normalize_y=False, random_state=0) -- 3 starts; fit time is the
  wall-clock time of .fit();
* ours: the `gp_fit` example (3 starts, HyperFitOptions::default()); fit and predict times are
  the ones it prints (wall clock inside the process, excluding CSV parsing);
* ours, BIC: the same example with `--relevance bic` (the opt-in Relevance::Prune: ML-II, then
  inputs switched off by the BIC), run right after the default one (A B B' A B B').

CPU seconds of the fit (less disturbed than wall clock on a loaded machine): sklearn,
time.process_time() around .fit(); ours, the whole child process (resource.getrusage: CSV
parsing and the predictions are included, an overestimate of ours).

Quality: the log marginal likelihood at the fitted hyper-parameters and the RMSE of the
posterior mean against f(x) = sin(3 x0) + 0.5 x1^2 - x2 x3 at the 1000 query points.
Prediction: mean and std at the 1000 query points from the N = 500 model (sklearn:
predict(return_std=True), best of 5 calls; ours: best of 5 predict_batch calls, each with a
fresh scratch, as the example does, once with the default PredictScratch::new() and once
with the opt-in fast path PredictScratch::fast(); the example prints the fast path's largest
differences from the default's).
Prints a Markdown table (ranges over rounds).
"""

import argparse
import subprocess
import sys
import time
import warnings

import numpy as np

from compare_common import child_cpu, ratio_cell, span
import sklearn
from sklearn.exceptions import ConvergenceWarning
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel


def f_true(x):
    return np.sin(3 * x[:, 0]) + 0.5 * x[:, 1] ** 2 - x[:, 2] * x[:, 3]


def sklearn_side(train, query, fq, predict):
    X, y = train[:, :-1], train[:, -1]
    kernel = ConstantKernel(1.0) * RBF(length_scale=np.ones(X.shape[1])) + WhiteKernel()
    gp = GaussianProcessRegressor(kernel, n_restarts_optimizer=2, normalize_y=False, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        t0, c0 = time.perf_counter(), time.process_time()
        gp.fit(X, y)
        fit_s, fit_cpu = time.perf_counter() - t0, time.process_time() - c0
    mean = gp.predict(query)
    rmse = float(np.sqrt(np.mean((mean - fq) ** 2)))
    pred_s = None
    if predict:
        best = float("inf")
        for _ in range(5):
            t0 = time.perf_counter()
            gp.predict(query, return_std=True)
            best = min(best, time.perf_counter() - t0)
        pred_s = best
    return {"lml": float(gp.log_marginal_likelihood_value_), "rmse": rmse, "fit": fit_s, "cpu": fit_cpu, "predict": pred_s}


def ours_side(binary, train_path, query_path, fq, extra=()):
    c0 = child_cpu()
    out = subprocess.run([binary, *extra, train_path, query_path], check=True, capture_output=True, text=True).stdout
    cpu = child_cpu() - c0
    info, rows = {}, []
    for line in out.splitlines():
        if line.startswith("#"):
            key, _, value = line[1:].partition("=")
            info[key.strip()] = value.strip()
        elif rows or line.endswith(",mean,std"):
            rows.append(line)
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    mean = data[:, -2]
    rmse = float(np.sqrt(np.mean((mean - fq) ** 2)))
    return {
        "lml": float(info["log marginal likelihood"]),
        "rmse": rmse,
        "fit": float(info["fit seconds"]),
        "cpu": cpu,
        "predict": float(info["predict seconds"].split()[0]),
        "predict_fast": float(info["predict fast seconds"].split()[0]),
        "fast_diff": info["predict fast max abs difference"],
        "finite": info.get("finite lengthscales", "?"),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ours", required=True, help="path of the release gp_fit example")
    ap.add_argument("--data", required=True, help="directory with gp_train_N.csv, gp_query_1000.csv")
    ap.add_argument("--sizes", type=int, nargs="+", default=[100, 500, 1000])
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args()
    query_path = f"{args.data}/gp_query_1000.csv"
    query = np.loadtxt(query_path, delimiter=",", skiprows=1)
    fq = f_true(query)
    results = {n: {"sk": [], "ours": [], "bic": []} for n in args.sizes}
    for r in range(args.rounds):
        for n in args.sizes:
            train_path = f"{args.data}/gp_train_{n}.csv"
            train = np.loadtxt(train_path, delimiter=",", skiprows=1)
            sk = sklearn_side(train, query, fq, predict=(n == 500))
            print(f"# round {r + 1} N={n} sklearn: {sk}", file=sys.stderr, flush=True)
            ours = ours_side(args.ours, train_path, query_path, fq)
            print(f"# round {r + 1} N={n} ours:    {ours}", file=sys.stderr, flush=True)
            bic = ours_side(args.ours, train_path, query_path, fq, ("--relevance", "bic"))
            print(f"# round {r + 1} N={n} ours, --relevance bic: {bic}", file=sys.stderr, flush=True)
            results[n]["sk"].append(sk)
            results[n]["ours"].append(ours)
            results[n]["bic"].append(bic)

    print(f"scikit-learn {sklearn.__version__}, numpy {np.__version__}; {args.rounds} rounds A B A B; one thread\n")
    print("| N | sklearn log ML | sklearn RMSE vs f | sklearn fit (CPU) | ours log ML | ours RMSE vs f | ours fit (CPU) | ratio sklearn/ours wall (CPU) |")
    print("|---|---|---|---|---|---|---|---|")
    for n, which in [(n, w) for n in args.sizes for w in ("ours", "bic")]:
        sk, us = results[n]["sk"], results[n][which]
        label = n if which == "ours" else f"{n}, ours `--relevance bic`"
        print(
            f"| {label} | {span([s['lml'] for s in sk], lambda v: f'{v:.4f}')} "
            f"| {span([s['rmse'] for s in sk], lambda v: f'{v:.5f}')} "
            f"| {span([s['fit'] for s in sk], lambda v: f'{v:.2f} s')} ({span([s['cpu'] for s in sk], lambda v: f'{v:.2f} s')}) "
            f"| {span([s['lml'] for s in us], lambda v: f'{v:.4f}')} "
            f"| {span([s['rmse'] for s in us], lambda v: f'{v:.5f}')} "
            f"| {span([s['fit'] for s in us], lambda v: f'{v:.3f} s')} ({span([s['cpu'] for s in us], lambda v: f'{v:.3f} s')}) "
            f"| {ratio_cell(sk, us)} |"
        )
    if 500 in results:
        sk, us = results[500]["sk"], results[500]["ours"]
        ratios = [a["predict"] / b["predict"] for a, b in zip(sk, us)]
        print(
            f"| predict mean + std, 1000 points, N = 500 | | | "
            f"{span([s['predict'] * 1e3 for s in sk], lambda v: f'{v:.1f} ms')} | | | "
            f"{span([s['predict'] * 1e3 for s in us], lambda v: f'{v:.1f} ms')} "
            f"| {span(ratios, lambda v: f'{v:.1f}×')} |"
        )
        ratios = [a["predict"] / b["predict_fast"] for a, b in zip(sk, us)]
        print(
            f"| predict, ours with PredictScratch::fast() (opt-in; max abs difference from the default: {us[-1]['fast_diff']}) | | | "
            f"{span([s['predict'] * 1e3 for s in sk], lambda v: f'{v:.1f} ms')} | | | "
            f"{span([s['predict_fast'] * 1e3 for s in us], lambda v: f'{v:.1f} ms')} "
            f"| {span(ratios, lambda v: f'{v:.1f}×')} |"
        )

    print("\n| N | ours: finite length-scales (last round) | ours `--relevance bic`: finite length-scales |")
    print("|---|---|---|")
    for n in args.sizes:
        print(f"| {n} | {results[n]['ours'][-1]['finite']} | {results[n]['bic'][-1]['finite']} |")


if __name__ == "__main__":
    main()
