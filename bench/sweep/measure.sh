#!/usr/bin/env bash
# Total agent steps per second of a two-seed sweep on this machine: both runs at once with the
# cores split between them (--jobs 2), against one run at a time on all cores (--jobs 1).
# Usage: bench/sweep/measure.sh [UGA_BINARY]   (default: target/release/uga)
set -euo pipefail
cd "$(dirname "$0")/../.."
uga=${1:-target/release/uga}
file=bench/sweep/space_invaders.toml
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
steps=$(( 2 * $(sed -n 's/^budget = { steps = \([0-9]*\) }/\1/p' "$file") ))
for jobs in 1 2; do
    start=$(date +%s.%N)
    "$uga" sweep "$file" --seeds 0-1 --jobs "$jobs" --out "$out/jobs$jobs" > "$out/jobs$jobs.txt" 2>&1
    end=$(date +%s.%N)
    awk -v j="$jobs" -v s="$steps" -v a="$start" -v b="$end" \
        'BEGIN { printf "--jobs %d: %d agent steps in %.1f s: %.0f steps/s\n", j, s, b - a, s / (b - a) }'
done
