#!/usr/bin/env bash
# The learning-stack benchmark: our candle networks and the same networks in JAX, both pinned to
# the same CPU cores and thread count, run in turn ROUNDS times (candle, JAX, candle, JAX, ...), so
# that a drift of the machine's speed hits both sides alike. Prints each side's median over the
# rounds and the median (and range) of the rounds' ratios, each round's ratio taken between
# neighbouring runs.
# Usage: scripts/bench_learning.sh [THREADS] [ROUNDS]   (defaults 1 and 3; needs `pip install jax`)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
threads="${1:-1}"
rounds="${2:-3}"
cores="0-$((threads - 1))"
cargo build --release -p policies --bench learning >/dev/null 2>&1 || cargo bench -p policies --bench learning --no-run
bench="$(ls -t target/release/deps/learning-* | grep -v '\.d$' | head -1)"
xla="--xla_cpu_multi_thread_eigen=$([ "$threads" = 1 ] && echo false || echo true) intra_op_parallelism_threads=$threads"
runs="$(mktemp)"
trap 'rm -f "$runs"' EXIT
for round in $(seq "$rounds"); do
    # One candle thread, as every harness command runs (see harness/src/main.rs).
    CANDLE_NUM_THREADS=1 RAYON_NUM_THREADS="$threads" taskset -c "$cores" "$bench" | sed "s/^/$round candle /" >>"$runs"
    XLA_FLAGS="$xla" taskset -c "$cores" python3 scripts/bench_jax.py | sed "s/^/$round jax /" >>"$runs"
done
echo "threads: $threads (cores $cores), rounds: $rounds"
python3 - "$runs" <<'EOF'
import statistics, sys
times, comments, names = {}, [], []
for line in open(sys.argv[1]):
    round_, side, name, *rest = line.split()
    if name.startswith("#"):
        if round_ == "1":
            comments.append(f"{side}: {name} {' '.join(rest)}")
        continue
    if side == "candle" and name not in names:
        names.append(name)
    times.setdefault((side, name), {})[round_] = float(rest[0])
print(f"{'measure':14} {'candle ms':>10} {'jax ms':>10} {'ratio':>7}  ratio range")
for name in names:
    ours, theirs = times[("candle", name)], times.get(("jax", name), {})
    ratios = [ours[r] / theirs[r] for r in ours if r in theirs]
    peer = f"{statistics.median(theirs.values()):10.1f}" if theirs else f"{'-':>10}"
    ratio = f"{statistics.median(ratios):7.2f}  {min(ratios):.2f} to {max(ratios):.2f}" if ratios else f"{'-':>7}"
    print(f"{name:14} {statistics.median(ours.values()):10.1f} {peer} {ratio}")
print("\n".join(comments))
EOF
