#!/usr/bin/env bash
# The paper's ball-throwing experiment (Pinsler et al. 2018, Sec. IV-A; constants in
# docs/TASKS.md) as one `supervisor sweep`, seeds 1..TRIALS, then the overlay plots:
# - ours, the default (ball_throw: model-based lower level and upper-level mean), its
#   true-reward reference and its 40-question variant for a person;
# - the paper's configuration (ball_throw_paper), its true-reward reference and 40-question
#   variant, the paper's baselines K = 1 and no ORM, and an entropy-bound variant;
# - active learning, 200 rollouts: ours at lambda in {0.3, 0.5, 0.9} (most informative pair),
#   and the paper's learner with the paper's criterion and with the most informative pair.
#
#   scripts/ball_experiment.sh [OUT_DIR] [TRIALS]      (default: runs/ball_experiment, 8)
#   SEEDS=81-88 scripts/ball_experiment.sh OUT_DIR     (a seed range A-B instead of 1..TRIALS)
#
# Writes OUT_DIR/<config>/<seed>/ (one run each; the in-process runner, which gives the
# episodes of the processes), OUT_DIR/table.md and table.csv (mean ± std over seeds), and
# OUT_DIR/plots/ (one figure per metric, one curve per config). LEVERS=1 adds the lever configs
# of configs/levers/ (issue 11's rows in docs/RESULTS.md) to the same table. Run it again after an
# interruption: the runs already done are kept. JOBS=N runs N at a time (default: the cores),
# BUILD=0 skips the cargo build.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/ball_experiment}
TRIALS=${2:-8}
SEEDS=${SEEDS:-1-$TRIALS}
case "$SEEDS" in
    [0-9]*-[0-9]*) FIRST=${SEEDS%-*} LAST=${SEEDS#*-} ;;
    *) echo "ball_experiment.sh: SEEDS must be a range A-B, got '$SEEDS'" >&2; exit 2 ;;
esac
if [ "${BUILD:-1}" != 0 ]; then
    cargo build --release -q --workspace --bins
fi
CONFIGS="configs/ball_throw.toml configs/ball_throw_true_reward.toml configs/ball_throw_person.toml configs/ball_throw_paper.toml configs/ball_throw_paper_true_reward.toml configs/ball_throw_paper_person.toml configs/ball_throw_k1.toml configs/ball_throw_no_orm.toml configs/ball_throw_paper_entropy_0.3.toml configs/ball_throw_lambda_0.3.toml configs/ball_throw_lambda_0.5.toml configs/ball_throw_lambda_0.9.toml configs/ball_throw_paper_lambda_0.3.toml configs/ball_throw_paper_lambda_0.5.toml configs/ball_throw_paper_lambda_0.9.toml configs/ball_throw_paper_lambda_0.3_informative.toml configs/ball_throw_paper_lambda_0.5_informative.toml configs/ball_throw_paper_lambda_0.9_informative.toml"
if [ "${LEVERS:-0}" != 0 ]; then
    CONFIGS="$CONFIGS $(ls configs/levers/*.toml | tr '\n' ' ')"
fi
# shellcheck disable=SC2086
./target/release/supervisor sweep $CONFIGS --seeds "$SEEDS" ${JOBS:+--jobs "$JOBS"} --out "$OUT"
# Issue 11's wall-time bar (the default at most 1.5x the paper's configuration): the ratio of
# the two configs' mean wall time of one run (each run's wall_seconds, written by the sweep),
# and its range over the seeds (default/paper of the same seed), appended to table.md.
ratio=$(for s in $(seq "$FIRST" "$LAST"); do
    d="$OUT/ball_throw/$s/wall_seconds" p="$OUT/ball_throw_paper/$s/wall_seconds"
    if [ -f "$d" ] && [ -f "$p" ]; then echo "$(cat "$d") $(cat "$p")"; fi
done | awk -v jobs="${JOBS:-$(nproc)}" '{ sd += $1; sp += $2; r = $1 / $2; if (n == 0 || r < lo) lo = r; if (n == 0 || r > hi) hi = r; n++ }
    END { if (n > 0 && sp > 0) printf "Wall time of one run, default / paper configuration (%d seeds): %.1f s / %.1f s = **%.2f×** (per seed %.2f–%.2f×; bar ≤ 1.5×; the sweep ran %s runs at a time)\n", n, sd / n, sp / n, sd / sp, lo, hi, jobs }')
if [ -n "$ratio" ]; then
    printf '\n%s\n' "$ratio" >> "$OUT/table.md"
    echo "$ratio"
fi
./target/release/supervisor report "$OUT/ball_throw" "$OUT/ball_throw_true_reward" "$OUT/ball_throw_person" "$OUT/ball_throw_paper" "$OUT/ball_throw_k1" "$OUT/ball_throw_no_orm" --out "$OUT/plots" > "$OUT/plots.md"
./target/release/supervisor report "$OUT"/ball_throw_lambda_* "$OUT"/ball_throw_paper_lambda_* --out "$OUT/plots_lambda" > "$OUT/plots_lambda.md"
echo "plots: $OUT/plots, $OUT/plots_lambda"
