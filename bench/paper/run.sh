#!/usr/bin/env bash
# The paper's experiments rerun with seeds, one sweep each, then one report per sweep and the
# results tables across them (docs/results.md says what each row means and how it was run):
#   transfer_from_space_invaders  scratch SpaceInvaders and Assault; within-game (frozen encoder,
#                                 another mode fine-tuned); cross-game (frozen encoder, last layer
#                                 replaced, fine-tuned), all from one SpaceInvaders agent per seed
#   shooters                      the universal agent, zero-shot DemonAttack
#   scratch_demon_attack          DemonAttack from scratch, STEPS as every stage, the baseline of
#                                 the universal agent's zero-shot score
# Every stage trains STEPS agent steps, so transfer and scratch meet at equal steps on the
# target game, at Nature DQN's update rate (a batch of 32 every 4 agent steps) on the paper's
# other settings. STEPS = paper runs the files as they are instead: the paper's episode budgets
# and update rate (a batch of 128 every agent step), cluster work. Running the same command
# again continues where it stopped (a study begun without save_replay: `uga sweep resume` each
# sweep, or this script of before 2026-12-17).
#
# Usage: bench/paper/run.sh OUT STEPS|paper [--seeds 0-2] [--launcher slurm] [--uga BINARY] [--quick]
#                          [-- UGA_SWEEP_FLAGS...]
#   --launcher slurm   every sweep as one array job (one core a task), submitted together
#   --quick            the CLI's quick look (2 envs, small updates): the pipeline in minutes
#   -- ...             flags for every `uga sweep`, e.g. -- --set eval_episodes=16
set -euo pipefail
cd "$(dirname "$0")/../.."
source bench/paper/common.sh
usage="usage: bench/paper/run.sh OUT STEPS|paper [--seeds 0-2] [--launcher slurm] [--uga BINARY] [--quick] [-- UGA_SWEEP_FLAGS...]"
out=${1:?$usage}
steps=${2:?$usage}
shift 2
seeds=0-2 launcher=local uga=target/release/uga quick=() extra=()
while (($#)); do
    case $1 in
    --) shift; extra=("$@"); break ;;
    --seeds) seeds=${2:?$usage}; shift 2 ;;
    --launcher) launcher=${2:?$usage}; shift 2 ;;
    --uga) uga=${2:?$usage}; shift 2 ;;
    --quick) quick=(--quick --scale 1); shift ;;
    *) echo "$usage" >&2; exit 2 ;;
    esac
done
[[ $steps =~ ^[1-9][0-9]*$ || $steps == paper ]] ||
    { echo "STEPS is a positive whole number or 'paper', not '$steps'" >&2; exit 2; }
[[ $launcher == local || $launcher == slurm ]] || { echo "--launcher is local or slurm, not '$launcher'" >&2; exit 2; }
mkdir -p "$out"
# A stopped run (Slurm's time limit, preemption, Ctrl-C) resumes with its replay memory, not an
# empty one: a resume then changes nothing the memory holds (about 70 MB a game per checkpoint).
common=(--seeds "$seeds" --set save_replay=true "${quick[@]}" "${extra[@]}")
budget=()
if [[ $steps != paper ]]; then
    common+=(--set agent.batch_size=32 --set agent.update_every=4)
    budget=(--set "stage.*.budget={steps=$steps}")
fi
launch=(--launcher "$launcher")
[[ $launcher == slurm ]] && launch+=(--cpus-per-task 1 --time 12:00:00)

# One sweep per curriculum, into OUT/<its name>; under Slurm, the array job's id is kept.
experiments=(transfer_from_space_invaders shooters scratch_demon_attack)
jobs=()
for name in "${experiments[@]}"; do
    printed=$("$uga" sweep "curricula/$name.toml" "${common[@]}" "${budget[@]}" "${launch[@]}" \
        --out "$out/$name")
    echo "$printed"
    jobs+=("$(job_of "$printed")")
done

# Slurm: wait for the arrays.
if [[ $launcher == slurm ]]; then
    wait_for_jobs "${jobs[@]}"
fi
for name in "${experiments[@]}"; do
    "$uga" sweep status "$out/$name"
    "$uga" report "$out/$name" >/dev/null
done
"$uga" results "$out"
