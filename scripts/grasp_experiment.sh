#!/usr/bin/env bash
# The grasping experiment of the paper (Sec. IV-B): 3 runs x 250 learning rollouts (seeds 1-3)
# of configs/grasp.toml, then a markdown table of success rate and correct-grasp-type rate over
# rollouts (per run and mean) and the `supervisor report` plots.
#
#   scripts/grasp_experiment.sh [OUT_DIR] [--supervisor]
#
# By default the runs use the in-process runner (target/release/inproc: the same state
# machines, no IPC; same episodes as the multi-process pipeline for the same seed); with
# --supervisor they go through `target/release/supervisor start`. Writes OUT_DIR/seed<N>/ (run
# directories), OUT_DIR/results.md and OUT_DIR/plots/*.svg. Release builds, one run at a time.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/grasp_experiment}
MODE=${2:-inproc}
SEEDS=${SEEDS:-"1 2 3"}
ROLLOUTS=${ROLLOUTS:-250}
cargo build --release --workspace --bins
mkdir -p "$OUT"
for s in $SEEDS; do
  dir="$OUT/seed$s"
  rm -rf "$dir"
  start=$(date +%s.%N)
  if [ "$MODE" = "--supervisor" ]; then
    ./target/release/supervisor start configs/grasp.toml --run-dir "$dir" --seed "$s" --rollouts "$ROLLOUTS" >"$OUT/seed$s.log" 2>&1
  else
    ./target/release/inproc configs/grasp.toml "$dir" --seed "$s" --rollouts "$ROLLOUTS" >"$OUT/seed$s.log" 2>&1
  fi
  end=$(date +%s.%N)
  echo "seed $s: $(echo "$end - $start" | bc) s" | tee -a "$OUT/timings.txt"
done
python3 - "$OUT" $SEEDS <<'PY'
import csv, sys, statistics as st
out, seeds = sys.argv[1], sys.argv[2:]
W = 50
runs = {}
for s in seeds:
    rows = list(csv.DictReader(open(f"{out}/seed{s}/episodes.csv")))
    demo = [float(r["success"]) for r in rows if r["phase"] == "initial"]
    learn = [r for r in rows if r["phase"] == "learning"]
    runs[s] = (demo, [float(r["success"]) for r in learn], [float(r["correct_option"]) for r in learn])
n = min(len(v[1]) for v in runs.values())
marks = list(range(W, n + 1, W)) or [n]
lines = ["# Grasping: 3 runs x %d learning rollouts (configs/grasp.toml)" % n, "",
         "Success rate (δ_lift) and correct-grasp-type rate over windows of %d learning rollouts ending at the given rollout; demonstrations: the 36 scripted ones." % W, "",
         "| rollouts | " + " | ".join(f"seed {s} success | seed {s} correct type" for s in seeds) + " | mean success | mean correct type |",
         "|---|" + "---|---|" * len(seeds) + "---|---|"]
def fmt(x): return f"{100*x:.0f} %"
demo_row = "| demos | " + " | ".join(f"{fmt(sum(runs[s][0])/max(1,len(runs[s][0])))} | – " for s in seeds) + f"| {fmt(st.mean(sum(runs[s][0])/max(1,len(runs[s][0])) for s in seeds))} | – |"
lines.append(demo_row)
for m in marks:
    cells, su, co = [], [], []
    for s in seeds:
        a = runs[s][1][m - W:m]; b = runs[s][2][m - W:m]
        su.append(sum(a) / len(a)); co.append(sum(b) / len(b))
        cells.append(f"{fmt(su[-1])} | {fmt(co[-1])}")
    lines.append(f"| {m - W + 1}–{m} | " + " | ".join(cells) + f" | {fmt(st.mean(su))} ± {100*st.pstdev(su):.0f} | {fmt(st.mean(co))} ± {100*st.pstdev(co):.0f} |")
open(f"{out}/results.md", "w").write("\n".join(lines) + "\n")
print("\n".join(lines))
PY
./target/release/supervisor report $(for s in $SEEDS; do echo "$OUT/seed$s"; done) --out "$OUT/plots" | tee "$OUT/report.md" || echo "supervisor report failed (see above)"
