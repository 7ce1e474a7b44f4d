# Shared by the bench/paper scripts (sourced, not run): the array job a `uga sweep --launcher
# slurm` submitted, and waiting for such jobs to end.

# The Slurm job id in what `uga sweep` printed; empty for the local launcher.
job_of() {
    sed -n 's/^submitted job \([0-9]*\):.*/\1/p' <<<"$1"
}

# Whether any of the given jobs is still queued or running (asked one at a time: squeue fails
# for a job Slurm has forgotten); empty ids are skipped.
any_queued() {
    local job
    for job in "$@"; do
        [[ -n $job ]] && squeue -h -j "$job" -o %i 2>/dev/null | grep -q . && return 0
    done
    return 1
}

# Waits until none of the given jobs is queued or running.
wait_for_jobs() {
    while any_queued "$@"; do sleep 30; done
}
