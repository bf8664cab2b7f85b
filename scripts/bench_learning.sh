#!/usr/bin/env bash
# The learning-stack benchmark: our candle networks and the same networks in JAX, both pinned to
# the same CPU cores and thread count, in one run; prints both figures and the ratio.
# Usage: scripts/bench_learning.sh [THREADS]   (default 1; needs `pip install jax`)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
threads="${1:-1}"
cores="0-$((threads - 1))"
cargo build --release -p policies --bench learning >/dev/null 2>&1 || cargo bench -p policies --bench learning --no-run
bench="$(ls -t target/release/deps/learning-* | grep -v '\.d$' | head -1)"
ours="$(RAYON_NUM_THREADS="$threads" taskset -c "$cores" "$bench")"
peer="$(XLA_FLAGS="--xla_cpu_multi_thread_eigen=$([ "$threads" = 1 ] && echo false || echo true) intra_op_parallelism_threads=$threads" \
    taskset -c "$cores" python3 scripts/bench_jax.py)"
echo "threads: $threads (cores $cores)"
comments=""
printf '%-14s %10s %10s %8s\n' measure "candle ms" "jax ms" "ratio"
while read -r name ms; do
    [[ "$name" == \#* ]] && { comments+="candle: $name $ms"$'\n'; continue; }
    theirs="$(awk -v n="$name" '$1 == n { print $2 }' <<<"$peer")"
    if [ -n "$theirs" ]; then
        printf '%-14s %10s %10s %8.2f\n' "$name" "$ms" "$theirs" "$(echo "$ms / $theirs" | bc -l)"
    else
        printf '%-14s %10s %10s %8s\n' "$name" "$ms" "-" "-"
    fi
done <<<"$ours"
printf '%s' "$comments"
grep '^#' <<<"$peer" | sed 's/^/jax: /'
