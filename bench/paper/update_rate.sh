#!/usr/bin/env bash
# Which update rate learns SpaceInvaders sooner per second of this machine, not per step
# (docs/results.md, "Which update rate learns sooner per second"): DQN from scratch
# (curricula/scratch_space_invaders.toml, the paper's settings with batches of 32) with one
# update every 4 agent steps (Nature DQN's rate) against one every agent step (the
# data-efficient rate), each given the agent steps that take about the same wall-clock time
# here; both print their wall-clock time beside their scores (`uga results`'s cost table), so
# the two budgets can be checked and chosen again on another machine. Seeds as given; running
# the same command again continues where it stopped.
#
# Usage: bench/paper/update_rate.sh OUT STEPS_EVERY_4 STEPS_EVERY_1 [--seeds 0-2] [--launcher slurm]
#                                  [--uga BINARY] [-- UGA_SWEEP_FLAGS...]
#   --launcher slurm   both sweeps as array jobs of one-core tasks, submitted together (on a
#                      one-node cluster of this machine, scripts/slurm-single-node.sh, every
#                      run gets a core of its own, as the speeds it was sized by were measured)
set -euo pipefail
cd "$(dirname "$0")/../.."
source bench/paper/common.sh
usage="usage: bench/paper/update_rate.sh OUT STEPS_EVERY_4 STEPS_EVERY_1 [--seeds 0-2] [--launcher slurm] [--uga BINARY] [-- UGA_SWEEP_FLAGS...]"
out=${1:?$usage}
every4=${2:?$usage}
every1=${3:?$usage}
shift 3
seeds=0-2 launcher=local uga=target/release/uga extra=()
while (($#)); do
    case $1 in
    --) shift; extra=("$@"); break ;;
    --seeds) seeds=${2:?$usage}; shift 2 ;;
    --launcher) launcher=${2:?$usage}; shift 2 ;;
    --uga) uga=${2:?$usage}; shift 2 ;;
    *) echo "$usage" >&2; exit 2 ;;
    esac
done
for s in "$every4" "$every1"; do
    [[ $s =~ ^[1-9][0-9]*$ ]] || { echo "a step budget is a positive whole number, not '$s'" >&2; exit 2; }
done
[[ $launcher == local || $launcher == slurm ]] || { echo "--launcher is local or slurm, not '$launcher'" >&2; exit 2; }
mkdir -p "$out"
launch=(--launcher "$launcher")
[[ $launcher == slurm ]] && launch+=(--cpus-per-task 1 --time 12:00:00)

# One sweep per rate, into OUT/every_4 and OUT/every_1, the same seeds; under Slurm, the
# array jobs' ids are kept.
jobs=()
sweep() { # NAME UPDATE_EVERY STEPS
    printed=$("$uga" sweep curricula/scratch_space_invaders.toml --seeds "$seeds" \
        --set agent.batch_size=32 --set "agent.update_every=$2" \
        --set "stage.*.budget={steps=$3}" "${launch[@]}" "${extra[@]}" --out "$out/$1")
    echo "$printed"
    jobs+=("$(job_of "$printed")")
}
sweep every_4 4 "$every4"
sweep every_1 1 "$every1"

# Slurm: wait for the arrays.
if [[ $launcher == slurm ]]; then
    wait_for_jobs "${jobs[@]}"
fi
for name in every_4 every_1; do
    "$uga" sweep status "$out/$name"
    "$uga" report "$out/$name" >/dev/null
done
"$uga" results "$out"
