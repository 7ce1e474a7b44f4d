#!/usr/bin/env bash
# The scaled ALE comparison of docs/curricula.md ("Against forgetting"): shooters.toml,
# shooters_rehearsal.toml and shooters_ewc.toml, each under seeds 0-2, at a budget that fits a
# small machine: 12,000 agent steps a game, Nature DQN's update rate (a batch of 32 every 4
# agent steps instead of the paper's 128 every step, 1/16 of its learner cost) and episodes cut
# at 18,000 frames (5 minutes of play: a greedy agent can idle through Phoenix's or
# DemonAttack's 108,000, which made one evaluation cost more than a stage), everything else as
# the files say. The nine runs go to Slurm as three array jobs of one core a task, so the
# scheduler keeps every core busy across the three sweeps; then one report per variant.
# Usage: bench/forgetting/ale.sh OUT_DIR [UGA_BINARY]   (needs sbatch: scripts/slurm-single-node.sh start)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${1:?usage: bench/forgetting/ale.sh OUT_DIR [UGA_BINARY]}
uga=${2:-target/release/uga}
settings=(--set agent.batch_size=32 --set agent.update_every=4 --set 'stage.*.budget={steps=12000}'
    --set env.max_episode_frames=18000)
mkdir -p "$out"
jobs=()
for variant in shooters shooters_rehearsal shooters_ewc; do
    printed=$("$uga" sweep "curricula/$variant.toml" --seeds 0-2 "${settings[@]}" \
        --launcher slurm --cpus-per-task 1 --time 04:00:00 --out "$out/$variant")
    echo "$printed"
    jobs+=("$(sed -n 's/^submitted job \([0-9]*\):.*/\1/p' <<<"$printed")")
done
# Wait for these three arrays (one at a time: squeue fails for a job Slurm has forgotten), then
# report each variant over its seeds.
queued() {
    for job in "${jobs[@]}"; do
        squeue -h -j "$job" -o %i 2>/dev/null | grep -q . && return 0
    done
    return 1
}
while queued; do sleep 30; done
for variant in shooters shooters_rehearsal shooters_ewc; do
    "$uga" sweep status "$out/$variant"
    "$uga" report "$out/$variant"
done
