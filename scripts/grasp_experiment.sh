#!/usr/bin/env bash
# The grasping experiment of the paper (Sec. IV-B) as one `supervisor sweep`: configs/grasp.toml
# over seeds 1..RUNS (250 learning rollouts each), the table and the plots.
#
#   scripts/grasp_experiment.sh [OUT_DIR] [RUNS] [--processes]      (default: runs/grasp_experiment, 3)
#
# By default the runs use the in-process runner (the same episodes as the processes); with
# --processes they go through `supervisor start`. Writes OUT_DIR/grasp/<seed>/, OUT_DIR/table.md,
# table.csv and OUT_DIR/plots/. Interrupted: run it again, the finished runs are kept.
# JOBS=N runs N at a time (default: the cores).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/grasp_experiment}
RUNS=${2:-3}
MODE=${3:-}
cargo build --release -q --workspace --bins
./target/release/supervisor sweep configs/grasp.toml --seeds "1-$RUNS" ${JOBS:+--jobs "$JOBS"} ${MODE:+--processes} --out "$OUT"
./target/release/supervisor report "$OUT/grasp" --out "$OUT/plots" > "$OUT/plots.md"
echo "plots: $OUT/plots"
