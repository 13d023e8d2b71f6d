#!/usr/bin/env bash
# The pipeline's own benchmarks (issue 6), each a ratio measured in this one run, release builds:
#  (a) one message hop through the runtime vs a raw iceoryx2 ping-pong of the same payload
#      between two processes (Action 256 B, RewardTable 16 KB, Dataset 393 KB);
#  (b) a full ball-throwing run (configs/ball_throw.toml, 550 episodes) through the processes
#      (`supervisor start`) vs the same state machines in one process (`inproc`), same seed,
#      wall time ratio, and whether episodes.csv is identical;
#  (c) GP update per rollout (push + set_targets) at N = 1000 vs N = 100.
#
# scripts/bench_pipeline.sh [ROUND_TRIPS] [CONFIG]    (defaults: 20000, configs/ball_throw.toml)
# Environment: BENCH_OUT=DIR keeps the runs there (default: a temporary directory).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-20000}
CONFIG=${2:-configs/ball_throw.toml}
OUT=${BENCH_OUT:-$(mktemp -d /tmp/prefhrl-bench.XXXXXX)}
mkdir -p "$OUT"

cargo build --release --workspace --bins -q
cargo build --release -q -p prefhrl-runtime --example hop_latency
cargo build --release -q -p prefhrl-supervisor --example gp_update

echo "== (a) hop latency: runtime vs raw iceoryx2, same payload, two processes"
./target/release/examples/hop_latency "$N" action reward_table dataset

echo
echo "== (b) full run through the processes vs in one process ($CONFIG)"
CFG="$OUT/bench.toml"
{ cat "$CONFIG"; printf '\n[supervisor]\nprogress_bar = false\n'; } > "$CFG"
# A config that already has a [supervisor] table: set the key there instead.
if [ "$(grep -c '^\[supervisor\]' "$CFG")" -gt 1 ]; then
    { sed '/^\[supervisor\]/a progress_bar = false' "$CONFIG"; } > "$CFG"
fi
rm -rf "$OUT/procs" "$OUT/inproc"
t0=$(date +%s.%N)
./target/release/supervisor start "$CFG" --run-dir "$OUT/procs" > "$OUT/procs.stdout" 2> "$OUT/procs.stderr"
t1=$(date +%s.%N)
./target/release/inproc "$CFG" "$OUT/inproc" > "$OUT/inproc.stdout" 2> "$OUT/inproc.stderr"
t2=$(date +%s.%N)
procs=$(echo "$t1 - $t0" | bc -l)
inproc=$(echo "$t2 - $t1" | bc -l)
printf 'processes (supervisor start, incl. start-up and shutdown): %.2f s\n' "$procs"
printf 'in-process (inproc):                                       %.2f s\n' "$inproc"
printf 'ratio processes / in-process: %.3f×  (target ≤ 1.05×)\n' "$(echo "$procs / $inproc" | bc -l)"
if cmp -s "$OUT/procs/episodes.csv" "$OUT/inproc/episodes.csv"; then
    echo "episodes.csv: identical ($(($(wc -l < "$OUT/procs/episodes.csv") - 1)) episodes)"
else
    echo "episodes.csv: DIFFERENT (diff $OUT/procs/episodes.csv $OUT/inproc/episodes.csv)"
fi
echo "inspect of the multi-process run: ./target/release/supervisor inspect $OUT/procs"
./target/release/supervisor inspect "$OUT/procs" | sed -n '/^critical path/,$p'

echo
echo "== (c) GP update per rollout as the data grows"
./target/release/examples/gp_update
