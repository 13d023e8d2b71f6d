#!/usr/bin/env bash
# Preference GP against BoTorch's PairwiseGP (issue 18): our `prefgp_fit` example and BoTorch
# on the same files (shared/prefgp/tests/data, its README says how they were made), in turn
# (A B A B), one thread each. Prints a Markdown table; the per-run figures go to stderr.
#
#   scripts/prefgp_compare.sh [ROUNDS]        (default: 3 rounds)
#
# The virtual environment is $GP_COMPARE_VENV (default $TMPDIR/prefhrl-gp-compare-venv, the one
# of scripts/gp_compare.sh); botorch and numpy come from PyPI on first use. PyPI's torch wheel,
# which botorch pulls in, brings its CUDA libraries: about 5.5 GB on disk (none is used here).
# BUILD=0 skips the cargo build; the binary is $CARGO_TARGET_DIR/release/examples/prefgp_fit
# (default target/).
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-3}
VENV=${GP_COMPARE_VENV:-${TMPDIR:-/tmp}/prefhrl-gp-compare-venv}
TARGET=${CARGO_TARGET_DIR:-target}

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
"$VENV/bin/python" -c "import botorch, numpy" 2>/dev/null || "$VENV/bin/pip" install -q --no-cache-dir botorch numpy

if [ "${BUILD:-1}" != 0 ]; then
    cargo build --release -q -p prefhrl-prefgp --example prefgp_fit
fi
BIN=$TARGET/release/examples/prefgp_fit
[ -x "$BIN" ] || { echo "missing $BIN" >&2; exit 1; }

env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE \
    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 BLIS_NUM_THREADS=1 \
    VECLIB_MAXIMUM_THREADS=1 NUMEXPR_NUM_THREADS=1 \
    "$VENV/bin/python" scripts/prefgp_compare.py --ours "$BIN" --data shared/prefgp/tests/data --rounds "$ROUNDS"
