#!/usr/bin/env bash
# The privileged-state oracle on every object: for each grasp object (and the peg), teleop demos
# of that object, the oracle trained on its own 50 demos with the default budget, and closed-loop
# trials at held-out evaluation states. Then the eggplant's success against the demo count.
# Prints a Markdown table and writes everything under OUT (default /tmp/jif-oracle).
#
#   scripts/oracle_check.sh [OUT] [TRIALS]     # TRIALS per cell, default 100
#
# HARNESS may name a built binary (default: `cargo run -q -p harness --`, the dev profile).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out="${1:-/tmp/jif-oracle}"
trials="${2:-100}"
read -r -a harness <<<"${HARNESS:-cargo run -q -p harness --}"
mkdir -p "$out"
results="$out/results.md"

rate() { # successes of a trials.csv
    awk -F, 'NR > 1 { s += $3; n++ } END { printf "%d/%d", s, n }' "$1"
}

cell() { # task object demos
    local task=$1 object=$2 demos=$3 data="$out/demos-$2"
    local policy="$out/policy-$2-$3" eval="$out/eval-$2-$3"
    local start=$SECONDS
    "${harness[@]}" train --encoder state --data "$data" --demos "$demos" --out "$policy" | tail -1
    local trained=$((SECONDS - start))
    "${harness[@]}" eval --policy "$policy" --task "$task" --object "$object" --trials "$trials" --gifs 2 --out "$eval"
    local steps
    steps=$(tail -n 1 "$policy/losses.csv" | cut -d, -f1)
    echo "| $object | $demos | $(rate "$eval/trials.csv") | $steps | ${trained} s |" >>"$results"
}

echo "| object | demos | success | training steps | training wall time |" >"$results"
echo "|---|---|---|---|---|" >>"$results"
demos() { # task object: 50 to train on and the 5 that `harness train` holds out for validation
    "${harness[@]}" demos --style teleop --task "$1" --objects "$2" --per-object 55 --image-size 32 \
        --out "$out/demos-$2" | tail -1
}
for object in eggplant banana lego screwdriver hammer; do
    demos grasp "$object"
    cell grasp "$object" 50
done
for count in 5 10 20; do
    cell grasp eggplant "$count"
done
demos peg peg
cell peg peg 50
cat "$results"
