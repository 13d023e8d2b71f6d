#!/usr/bin/env bash
# The pipeline's own benchmarks (issue 6), each a ratio measured in this one run, release builds:
#  (a) one message hop through the runtime vs a raw iceoryx2 ping-pong of the same payload
#      between two processes (Action 256 B, RewardTable 16 KB, Dataset 393 KB);
#  (b) a full ball-throwing run (configs/ball_throw.toml, 550 episodes) through the processes
#      (`supervisor start`) vs the same state machines in one process (`inproc`), same seed:
#      the median over $B_PAIRS back-to-back pairs of the wall-time ratio (and with the Chrome
#      traces off), and whether episodes.csv is identical;
#  (c) GP update per rollout (push + set_targets) at N = 1000 vs N = 100;
#  (d) episodes in flight: CONFIG through the processes with run.episodes_in_flight = F for
#      each F in $IN_FLIGHT and seed in $SEEDS: physics idle (supervisor inspect), wall time,
#      and the learning (ball: mean true reward and correct option over learning rollouts
#      400–500; grasp: success and correct grasp type over the last 50 learning rollouts).
#      `SECTIONS=d scripts/bench_pipeline.sh 0 configs/grasp.toml` runs it on grasping;
#  (e) issue 11's wall-time bar: CONFIG against the paper's configuration
#      ($PAPER_CONFIG, default configs/ball_throw_paper.toml) through the processes
#      (`supervisor start`), A B A B ($E_PAIRS pairs, the order alternating), the wall and CPU
#      (user + sys of the supervisor and its children) of each run, each pair's wall ratio and
#      their median (the bar: ≤ 1.5×).
#
# scripts/bench_pipeline.sh [ROUND_TRIPS] [CONFIG]    (defaults: 20000, configs/ball_throw.toml)
# Environment: BENCH_OUT=DIR keeps the runs there (default: a temporary directory);
# SECTIONS="a b c d e" (default: all); B_PAIRS=3 for (b); IN_FLIGHT="1 2 4" and SEEDS="1" for (d);
# E_PAIRS=2 and PAPER_CONFIG for (e).
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-20000}
CONFIG=${2:-configs/ball_throw.toml}
OUT=${BENCH_OUT:-$(mktemp -d /tmp/prefhrl-bench.XXXXXX)}
SECTIONS=${SECTIONS:-a b c d e}
E_PAIRS=${E_PAIRS:-2}
PAPER_CONFIG=${PAPER_CONFIG:-configs/ball_throw_paper.toml}
IN_FLIGHT=${IN_FLIGHT:-1 2 4}
SEEDS=${SEEDS:-1}
B_PAIRS=${B_PAIRS:-3}
mkdir -p "$OUT"
want() { case " $SECTIONS " in *" $1 "*) return 0 ;; *) return 1 ;; esac; }

# CONFIG (or $3) with the progress bar off (and `run.episodes_in_flight` = $2 if given) → $1.
bench_config() {
    local src=${3:-$CONFIG}
    { cat "$src"; printf '\n[supervisor]\nprogress_bar = false\n'; } > "$1"
    # A config that already has a [supervisor] table: set the key there instead.
    if [ "$(grep -c '^\[supervisor\]' "$1")" -gt 1 ]; then
        { sed '/^\[supervisor\]/a progress_bar = false' "$src"; } > "$1"
    fi
    if [ -n "${2:-}" ]; then
        sed -i "s/^episodes_in_flight *=.*/episodes_in_flight = $2/" "$1"
        grep -q "^episodes_in_flight = $2\$" "$1" || sed -i "/^\[run\]/a episodes_in_flight = $2" "$1"
    fi
}

cargo build --release --workspace --bins -q
if want a; then cargo build --release -q -p prefhrl-runtime --example hop_latency; fi
if want c; then cargo build --release -q -p prefhrl-gp --example gp_update; fi
# The binaries (CARGO_TARGET_DIR if set).
BIN=${CARGO_TARGET_DIR:-target}/release

if want a; then
echo "== (a) hop latency: runtime vs raw iceoryx2, same payload, two processes"
"$BIN"/examples/hop_latency "$N" action reward_table dataset
echo
fi

if want b; then
echo "== (b) full run through the processes vs in one process ($CONFIG), $B_PAIRS pairs"
CFG="$OUT/bench.toml"
bench_config "$CFG"
# One pair = one run each way, back to back (the order alternates from pair to pair), so a
# change of the machine's speed during the benchmark hits both sides of a ratio alike; the
# figure is the median of the pairs' ratios (single runs here vary by ±15 % from the host).
# Each pair also runs the processes with the Chrome traces off (PREFHRL_NO_CHROME_TRACE=1),
# which shows what the tracing itself costs.
ratios=()
untraced_ratios=()
for pair in $(seq 1 "$B_PAIRS"); do
    rm -rf "$OUT/procs$pair" "$OUT/untraced$pair" "$OUT/inproc$pair"
    run_procs() {
        local t0 t1; t0=$(date +%s.%N)
        "$BIN"/supervisor start "$CFG" --run-dir "$OUT/procs$pair" > "$OUT/procs$pair.stdout" 2> "$OUT/procs$pair.stderr"
        t1=$(date +%s.%N); procs=$(echo "$t1 - $t0" | bc -l)
    }
    run_untraced() {
        local t0 t1; t0=$(date +%s.%N)
        PREFHRL_NO_CHROME_TRACE=1 "$BIN"/supervisor start "$CFG" --run-dir "$OUT/untraced$pair" > "$OUT/untraced$pair.stdout" 2> "$OUT/untraced$pair.stderr"
        t1=$(date +%s.%N); untraced=$(echo "$t1 - $t0" | bc -l)
    }
    run_inproc() {
        local t0 t1; t0=$(date +%s.%N)
        "$BIN"/inproc "$CFG" "$OUT/inproc$pair" > "$OUT/inproc$pair.stdout" 2> "$OUT/inproc$pair.stderr"
        t1=$(date +%s.%N); inproc=$(echo "$t1 - $t0" | bc -l)
    }
    if [ $((pair % 2)) -eq 1 ]; then run_procs; run_inproc; run_untraced; else run_untraced; run_inproc; run_procs; fi
    ratio=$(echo "$procs / $inproc" | bc -l)
    untraced_ratio=$(echo "$untraced / $inproc" | bc -l)
    ratios+=("$ratio")
    untraced_ratios+=("$untraced_ratio")
    same="episodes.csv identical ($(($(wc -l < "$OUT/procs$pair/episodes.csv") - 1)) episodes)"
    for other in "$OUT/inproc$pair" "$OUT/untraced$pair"; do
        cmp -s "$OUT/procs$pair/episodes.csv" "$other/episodes.csv" || same="episodes.csv DIFFERENT (diff $OUT/procs$pair/episodes.csv $other/episodes.csv)"
    done
    printf 'pair %d: processes (supervisor start, incl. start-up and shutdown) %.2f s, untraced %.2f s, in-process (inproc) %.2f s; ratio %.3f× (untraced %.3f×); %s\n' \
        "$pair" "$procs" "$untraced" "$inproc" "$ratio" "$untraced_ratio" "$same"
done
median() { printf '%s\n' "$@" | sort -g | awk '{v[NR]=$1} END {print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2}'; }
printf 'ratio processes / in-process, median of %d pairs: %.3f×  (target ≤ 1.05×); Chrome traces off: %.3f×\n' "$B_PAIRS" "$(median "${ratios[@]}")" "$(median "${untraced_ratios[@]}")"
echo "inspect of the first multi-process run: $BIN/supervisor inspect $OUT/procs1"
"$BIN"/supervisor inspect "$OUT/procs1" | sed -n '/^critical path/,$p'
echo
fi

if want c; then
echo "== (c) GP update per rollout as the data grows"
"$BIN"/examples/gp_update
echo
fi

if want d; then
echo "== (d) episodes in flight through the processes ($CONFIG; F in $IN_FLIGHT, seeds $SEEDS)"
for f in $IN_FLIGHT; do
    bench_config "$OUT/inflight_f$f.toml" "$f"
    for seed in $SEEDS; do
        dir="$OUT/inflight_f${f}_s$seed"
        rm -rf "$dir"
        t0=$(date +%s.%N)
        "$BIN"/supervisor start "$OUT/inflight_f$f.toml" --seed "$seed" --run-dir "$dir" > "$dir.stdout" 2> "$dir.stderr"
        t1=$(date +%s.%N)
        echo "$t1 - $t0" | bc -l > "$dir.wall"
        "$BIN"/supervisor inspect "$dir" > "$dir.inspect"
    done
done
python3 - "$OUT" "$IN_FLIGHT" "$SEEDS" <<'PY'
import csv, re, statistics as st, sys
out, fs, seeds = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
def ms(xs, fmt):
    sd = st.stdev(xs) if len(xs) > 1 else 0.0
    return (fmt + " ± " + fmt).format(st.mean(xs), sd) if len(xs) > 1 else fmt.format(xs[0])
grasp = None
for f in fs:
    wall, share, span_share, per, rate, rew, corr, wait_p = [], [], [], [], [], [], [], []
    for s in seeds:
        d = f"{out}/inflight_f{f}_s{s}"
        wall.append(float(open(d + ".wall").read()))
        text = open(d + ".inspect").read()
        m = re.search(r"physics idle waiting for an Action: ([\d.]+) s of ([\d.]+) s wall .* = ([\d.]+) %", text)
        share.append(float(m.group(3)))
        m = re.search(r"robot's span \(first Scene → last Outcome, ([\d.]+) s\): ([\d.]+) % idle; ([\d.]+) ms idle per action; ([\d.]+) rollouts/s", text)
        span_share.append(float(m.group(2))); per.append(float(m.group(3))); rate.append(float(m.group(4)))
        m = re.search(r"waiting for: perception \(until Candidates sent\) [\d.]+ s \(([\d.]+) %\)", text)
        wait_p.append(float(m.group(1)) if m else float("nan"))
        learning = [r for r in csv.DictReader(open(d + "/episodes.csv")) if r["phase"] != "initial"]
        if grasp is None:
            grasp = learning[0].get("success", "") != ""
            what = ("success", "correct type", "last 50 learning rollouts") if grasp else ("reward", "correct option", "400–500")
            print(f"| F | wall (supervisor start) | physics idle / wall to last PolicySet | idle / robot's span | idle per action | of it waiting for perception | rollouts/s | {what[0]} {what[2]} | {what[1]} {what[2]} |")
            print("|---|---|---|---|---|---|---|---|---|")
        rows = learning[-50:] if grasp else learning[400:500]
        if grasp:
            rew.append(100 * st.mean(float(r["success"]) for r in rows))
        else:
            rew.append(st.mean(float(r["true_reward"]) for r in rows))
        corr.append(100 * st.mean(float(r["correct_option"]) for r in rows))
    rfmt = '{:.1f}' if grasp else '{:.3f}'
    print(f"| {f} | {ms(wall, '{:.1f}')} s | {ms(share, '{:.1f}')} % | {ms(span_share, '{:.1f}')} % | {ms(per, '{:.2f}')} ms | {ms(wait_p, '{:.1f}')} % | {ms(rate, '{:.1f}')} | {ms(rew, rfmt)}{' %' if grasp else ''} | {ms(corr, '{:.1f}')} % |")
PY
fi

if want e; then
echo "== (e) wall time through the processes: $CONFIG (A) vs $PAPER_CONFIG (B), $E_PAIRS pairs A B / B A"
bench_config "$OUT/e_a.toml" "" "$CONFIG"
bench_config "$OUT/e_b.toml" "" "$PAPER_CONFIG"
# One run: wall and CPU (user + sys, the supervisor and its children) from /usr/bin/time.
run_e() {
    local side=$1 pair=$2 dir="$OUT/e_$1$2"
    rm -rf "$dir"
    /usr/bin/time -f '%e %U %S' -o "$dir.time" "$BIN"/supervisor start "$OUT/e_$side.toml" --run-dir "$dir" > "$dir.stdout" 2> "$dir.stderr"
}
e_ratios=()
for pair in $(seq 1 "$E_PAIRS"); do
    if [ $((pair % 2)) -eq 1 ]; then run_e a "$pair"; run_e b "$pair"; else run_e b "$pair"; run_e a "$pair"; fi
    read -r wa ua sa < "$OUT/e_a$pair.time"
    read -r wb ub sb < "$OUT/e_b$pair.time"
    r=$(echo "$wa / $wb" | bc -l)
    e_ratios+=("$r")
    printf 'pair %d: A %.2f s wall (CPU %.2f s), B %.2f s wall (CPU %.2f s): wall ratio A/B %.2f×, CPU ratio %.2f×; load average %s\n' \
        "$pair" "$wa" "$(echo "$ua + $sa" | bc -l)" "$wb" "$(echo "$ub + $sb" | bc -l)" "$r" "$(echo "($ua + $sa) / ($ub + $sb)" | bc -l)" "$(cut -d' ' -f1-3 /proc/loadavg)"
done
median() { printf '%s\n' "$@" | sort -g | awk '{v[NR]=$1} END {print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2}'; }
printf 'wall ratio %s / %s, median of %d pairs: %.2f×  (issue 11: ≤ 1.5×)\n' "$(basename "$CONFIG" .toml)" "$(basename "$PAPER_CONFIG" .toml)" "$E_PAIRS" "$(median "${e_ratios[@]}")"
echo
fi
