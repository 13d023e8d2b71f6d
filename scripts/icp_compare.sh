#!/usr/bin/env bash
# Point-to-plane ICP against small_gicp (issue 18): our `icp_match` example and small_gicp's
# PLANE_ICP on the same clouds (shared/icp/tests/data, its README says how they were made), in
# turn (A B A B), one thread each. Prints a Markdown table; the per-run figures go to stderr.
#
#   scripts/icp_compare.sh [ROUNDS]        (default: 3 rounds)
#
# The virtual environment is $GP_COMPARE_VENV (default $TMPDIR/prefhrl-gp-compare-venv, the one
# of scripts/gp_compare.sh); small_gicp and numpy come from PyPI on first use. BUILD=0 skips the
# cargo build; the binary is $CARGO_TARGET_DIR/release/examples/icp_match (default target/).
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS=${1:-3}
VENV=${GP_COMPARE_VENV:-${TMPDIR:-/tmp}/prefhrl-gp-compare-venv}
TARGET=${CARGO_TARGET_DIR:-target}

if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
fi
"$VENV/bin/python" -c "import small_gicp, numpy" 2>/dev/null || "$VENV/bin/pip" install -q small_gicp numpy

if [ "${BUILD:-1}" != 0 ]; then
    cargo build --release -q -p prefhrl-icp --example icp_match
fi
BIN=$TARGET/release/examples/icp_match
[ -x "$BIN" ] || { echo "missing $BIN" >&2; exit 1; }

env OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 \
    "$VENV/bin/python" scripts/icp_compare.py --ours "$BIN" --data shared/icp/tests/data --rounds "$ROUNDS"
