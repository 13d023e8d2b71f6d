#!/usr/bin/env bash
# GP regression against scikit-learn (issue 18): our `gp_fit` example and scikit-learn's
# GaussianProcessRegressor on the same files (shared/gp/tests/data, its README says how they
# were made), in turn (A B A B), one thread each; after each default run of ours, the same
# example with `--relevance bic` (the opt-in pruning of inputs by the BIC after ML-II). Prints a
# Markdown table with a row for each (and the length-scales each keeps finite); the per-run
# figures go to stderr.
#
#   scripts/gp_compare.sh [ROUNDS] [N ...]        (default: 2 rounds, N = 100 500 1000)
#
# The virtual environment lives in $GP_COMPARE_VENV (default $TMPDIR/prefhrl-gp-compare-venv)
# and gets scikit-learn and numpy from PyPI on first use. BUILD=0 skips the cargo build; the
# binary is $CARGO_TARGET_DIR/release/examples/gp_fit (default target/).
#
# The preference GP against BoTorch and ICP against small_gicp: scripts/prefgp_compare.sh and
# scripts/icp_compare.sh (same virtual environment).
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-2}
shift || true
SIZES=${*:-100 500 1000}
VENV=${GP_COMPARE_VENV:-${TMPDIR:-/tmp}/prefhrl-gp-compare-venv}
TARGET=${CARGO_TARGET_DIR:-target}

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
"$VENV/bin/python" -c "import sklearn, numpy" 2>/dev/null || "$VENV/bin/pip" install -q scikit-learn numpy

if [ "${BUILD:-1}" != 0 ]; then
    cargo build --release -q -p prefhrl-gp --example gp_fit
fi
BIN=$TARGET/release/examples/gp_fit
[ -x "$BIN" ] || { echo "missing $BIN" >&2; exit 1; }

# One thread for every BLAS / OpenMP runtime numpy or scipy might use. OPENBLAS_CORETYPE and
# OPENBLAS_L2_SIZE (set on some machines to pin OpenBLAS's kernels) are removed for this
# command only, so numpy runs the kernels OpenBLAS picks for this CPU.
env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE \
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 BLIS_NUM_THREADS=1 \
    VECLIB_MAXIMUM_THREADS=1 NUMEXPR_NUM_THREADS=1 \
    "$VENV/bin/python" scripts/gp_compare.py --ours "$BIN" --data shared/gp/tests/data \
    --rounds "$ROUNDS" --sizes $SIZES
