#!/usr/bin/env bash
# The learning-stack benchmark: our candle networks and the same networks in JAX, both pinned to
# the same CPU cores and thread count. Both sides stay running side by side, each set up and warmed
# once, and are asked in turn (candle, JAX, then JAX, candle in the next round, a pause between
# requests so that neither side's idle threads still spin) for the median of a few calls of each
# measure: the two sides of every ratio are timed seconds apart, so that the host's drift, which
# here moves both by up to two times within minutes, cancels. Prints each side's median over the
# rounds and the median (and range) of the rounds' ratios.
# Usage: scripts/bench_learning.sh [THREADS] [ROUNDS]   (defaults 1 and 15; needs `pip install jax`)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
threads="${1:-1}"
rounds="${2:-15}"
cores="0-$((threads - 1))"
cargo build --release -p policies --bench learning >/dev/null 2>&1 || cargo bench -p policies --bench learning --no-run
bench="$(ls -t target/release/deps/learning-* | grep -v '\.d$' | head -1)"
xla="--xla_cpu_multi_thread_eigen=$([ "$threads" = 1 ] && echo false || echo true) intra_op_parallelism_threads=$threads"
echo "threads: $threads (cores $cores), rounds: $rounds"
python3 - "$threads" "$cores" "$rounds" "$bench" "$xla" <<'EOF'
import os, statistics, subprocess, sys, time
threads, cores, rounds, bench, xla = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
# (measure, calls per request): each request's figure is the median of its calls.
measures = [("cnn_step", 3), ("policy_step", 3), ("ddim10_chunk", 11), ("jif_step", 3)]

def start(side, command, env):
    process = subprocess.Popen(["taskset", "-c", cores, *command], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True, env={**os.environ, **env})
    comments = []
    for line in process.stdout:
        if line.strip() == "ready":
            return process, comments
        comments.append(f"{side}: {line.strip()}")
    sys.exit(f"bench_learning: the {side} side ended before it was ready")

def ask(process, name, calls):
    time.sleep(0.05)
    process.stdin.write(f"{name} {calls}\n")
    process.stdin.flush()
    answer = process.stdout.readline().split()
    if len(answer) != 2 or answer[0] != name:
        sys.exit(f"bench_learning: asked for {name}, got {answer}")
    return float(answer[1])

# One candle thread, as every harness command runs (see harness/src/main.rs).
candle, comments = start("candle", [bench], {"LEARNING_BENCH_SERVE": "1", "CANDLE_NUM_THREADS": "1", "RAYON_NUM_THREADS": threads})
jax, jax_comments = start("jax", ["python3", "scripts/bench_jax.py", "--serve"], {"XLA_FLAGS": xla})
times = {}
for round_ in range(rounds):
    for name, calls in measures:
        sides = [("candle", candle), ("jax", jax)]
        for side, process in sides if round_ % 2 == 0 else sides[::-1]:
            times.setdefault((side, name), []).append(ask(process, name, calls))
for process in (candle, jax):
    process.stdin.close()
    process.wait()
print(f"{'measure':14} {'candle ms':>10} {'jax ms':>10} {'ratio':>7}  ratio range")
for name, _ in measures:
    ours, theirs = times[("candle", name)], times[("jax", name)]
    ratios = [a / b for a, b in zip(ours, theirs)]
    print(f"{name:14} {statistics.median(ours):10.1f} {statistics.median(theirs):10.1f} "
          f"{statistics.median(ratios):7.2f}  {min(ratios):.2f} to {max(ratios):.2f}")
print("\n".join(comments + jax_comments))
EOF
