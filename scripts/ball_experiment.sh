#!/usr/bin/env bash
# The paper's ball-throwing experiment (Pinsler et al. 2018, Sec. IV-A; constants in
# docs/TASKS.md): 4 trials x 500 rollouts for ours, K = 1 and no-ORM (plus two references:
# ours given the true reward, and ours with an entropy bound on REPS), and 4 trials x 200
# rollouts for each active-learning threshold lambda in {0.3, 0.5, 0.9}. Writes a markdown
# results table (mean ± std over trials).
#
#   scripts/ball_experiment.sh [OUT_DIR] [TRIALS]      (default: runs/ball_experiment, 4)
#
# Uses the release in-process runner (target/release/inproc: the same state machines as the
# multi-process pipeline, identical numbers for the same seed). Trial i uses seed i. Set
# PARALLEL=N to run N trials at once (default 2), BUILD=0 to skip the cargo build.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-runs/ball_experiment}
TRIALS=${2:-4}
PARALLEL=${PARALLEL:-2}
if [ "${BUILD:-1}" != 0 ]; then
    cargo build --release -q -p prefhrl-inproc
fi
BIN=target/release/inproc
[ -x "$BIN" ] || { echo "missing $BIN" >&2; exit 1; }
mkdir -p "$OUT"

# name:config
EXPERIMENTS="ours:configs/ball_throw.toml k1:configs/ball_throw_k1.toml no_orm:configs/ball_throw_no_orm.toml true_reward:configs/ball_throw_true_reward.toml entropy_0.3:configs/ball_throw_entropy_0.3.toml lambda_0.3:configs/ball_throw_lambda_0.3.toml lambda_0.5:configs/ball_throw_lambda_0.5.toml lambda_0.9:configs/ball_throw_lambda_0.9.toml"

start=$(date +%s)
jobs=()
for e in $EXPERIMENTS; do
    name=${e%%:*}
    cfg=${e#*:}
    for t in $(seq 1 "$TRIALS"); do
        jobs+=("$name $cfg $t")
    done
done
printf '%s\n' "${jobs[@]}" | xargs -P "$PARALLEL" -L 1 sh -c '
    name=$0; cfg=$1; t=$2
    dir="'"$OUT"'/$name/trial$t"
    mkdir -p "$dir"
    s0=$(date +%s.%N)
    if ! "'"$BIN"'" "$cfg" "$dir" --seed "$t" > "$dir/summary.stdout" 2> "$dir/stderr.log"; then
        echo "FAILED: $name trial $t (see $dir/stderr.log)" >&2; exit 255
    fi
    echo "$(date +%s.%N) $s0" | awk "{printf \"%.2f\n\", \$1 - \$2}" > "$dir/wall_seconds"
    echo "done: $name trial $t ($(cat "$dir/wall_seconds") s)"
'
end=$(date +%s)

python3 - "$OUT" "$TRIALS" "$((end - start))" <<'PY'
import csv, os, statistics as st, sys

out, trials, wall = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])

def load(name):
    runs = []
    for t in range(1, trials + 1):
        d = os.path.join(out, name, f"trial{t}")
        rows = list(csv.DictReader(open(os.path.join(d, "episodes.csv"))))
        learn = [r for r in rows if r["phase"] != "initial"]
        wall_s = float(open(os.path.join(d, "wall_seconds")).read())
        runs.append((rows, learn, wall_s))
    return runs

def window(learn, lo, hi, col):
    w = learn[lo:hi]
    return st.mean(float(r[col]) for r in w) if w else float("nan")

def ms(xs, fmt="{:.2f}"):
    xs = [x for x in xs if x == x]
    if not xs:
        return "–"
    sd = st.stdev(xs) if len(xs) > 1 else 0.0
    return (fmt + " ± " + fmt).format(st.mean(xs), sd)

lines = [f"# Ball throwing: results ({trials} trials, seeds 1–{trials})", ""]
lines.append("Windows are learning rollouts (after the initial rollouts): the value at N is the mean over")
lines.append("rollouts N−50 … N (reward, fraction of ceiling) — e.g. 500 is rollouts 450–500; \"400–500\"")
lines.append("is the mean over rollouts 400–500. Correct option: fraction of rollouts whose option has the")
lines.append("higher reward ceiling at their context, over rollouts 400–500 (200 runs: 100–200). mean ± std over trials.")
lines.append("")
lines.append("| method | reward @100 | @200 | @500 | reward 400–500 | ceiling fraction @100 | @200 | @500 | correct option | queries |")
lines.append("|---|---|---|---|---|---|---|---|---|---|")
for name, label in (("ours", "ours (K = 2, ORM)"), ("k1", "K = 1"), ("no_orm", "no ORM"),
                    ("true_reward", "ours given the true reward (reference)"), ("entropy_0.3", "ours + entropy bound 0.3 (variant)")):
    runs = load(name)
    cols = []
    for col in ("true_reward", "ceiling_fraction"):
        for n in (100, 200, 500):
            cols.append(ms([window(l, n - 50, n, col) for _, l, _ in runs]))
        if col == "true_reward":
            cols.append(ms([window(l, 400, 500, col) for _, l, _ in runs]))
    corr = ms([window(l, 400, 500, "correct_option") for _, l, _ in runs], "{:.3f}")
    q = ms([sum(int(r["queried"]) for r in rows) for rows, _, _ in runs], "{:.0f}")
    lines.append(f"| {label} | " + " | ".join(cols[:4]) + " | " + " | ".join(cols[4:]) + f" | {corr} | {q} |")
lines.append("")
lines.append("Active learning (200 learning rollouts): queries counted over the whole run (initial rollouts included) and over the 200 learning rollouts.")
lines.append("")
lines.append("| λ | reward @100 | @200 | reward 100–200 | ceiling fraction @200 | correct option 100–200 | queries (all) | queries (learning) |")
lines.append("|---|---|---|---|---|---|---|---|")
for lam in ("0.3", "0.5", "0.9"):
    runs = load(f"lambda_{lam}")
    r100 = ms([window(l, 50, 100, "true_reward") for _, l, _ in runs])
    r200 = ms([window(l, 150, 200, "true_reward") for _, l, _ in runs])
    r1 = ms([window(l, 100, 200, "true_reward") for _, l, _ in runs])
    cf = ms([window(l, 150, 200, "ceiling_fraction") for _, l, _ in runs])
    corr = ms([window(l, 100, 200, "correct_option") for _, l, _ in runs], "{:.3f}")
    qa = ms([sum(int(r["queried"]) for r in rows) for rows, _, _ in runs], "{:.0f}")
    ql = ms([sum(int(r["queried"]) for r in l) for _, l, _ in runs], "{:.0f}")
    lines.append(f"| {lam} | {r100} | {r200} | {r1} | {cf} | {corr} | {qa} | {ql} |")
lines.append("")
ours = load("ours")
lines.append(f"Wall time: one 500-rollout run (ours) {ms([w for _, _, w in ours], '{:.1f}')} s; "
             f"the whole experiment {wall} s with {os.environ.get('PARALLEL', '2')} trials in parallel.")
lines.append("")
lines.append("Paper (Fig. 2–4): reward 2.1 after 500 rollouts; correct option 97 % (75 % without ORM); "
             "≈ 60 queries at λ = 0.3 and ≈ 10 at λ = 0.9 over 200 rollouts; reward ≈ 2.05 for λ ≤ 0.5, ≈ 1.85 at λ = 0.9.")
text = "\n".join(lines) + "\n"
open(os.path.join(out, "results.md"), "w").write(text)
print(text)
PY
