#!/usr/bin/env bash
# A real one-node Slurm cluster on a Debian machine, from Debian's packages, for the sweep tests.
#   scripts/slurm-single-node.sh start   install (if needed) and start munged, slurmctld, slurmd,
#                                        as an empty cluster: jobs saved by an earlier start
#                                        are dropped (a machine restored from a snapshot would
#                                        otherwise come up running them, its node allocated)
#   scripts/slurm-single-node.sh stop    stop the daemons this script started
# Needs root. On a real cluster none of this is needed: `uga sweep --launcher slurm` only calls
# sbatch, and slurm.conf is the administrator's.
set -euo pipefail
cmd=${1:-start}

stop() {
    for pid in /run/slurmd.pid /run/slurmctld.pid /run/munge/munged.pid; do
        if [ -f "$pid" ]; then kill "$(cat "$pid")" 2>/dev/null || true; rm -f "$pid"; fi
    done
}

start() {
    if [ "$(id -u)" != 0 ]; then echo "slurm-single-node: needs root" >&2; exit 1; fi
    if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
        echo "slurm-single-node: installing slurm-wlm and munge from Debian"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
    fi
    stop
    mkdir -p /etc/munge /var/log/munge /run/munge /var/spool/slurmctld /var/spool/slurmd /etc/slurm
    [ -f /etc/munge/munge.key ] || dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null
    chown -R munge:munge /etc/munge /var/log/munge /run/munge
    chmod 400 /etc/munge/munge.key
    local host cpus
    host=$(hostname -s)
    cpus=$(nproc)
    cat > /etc/slurm/slurm.conf <<CONF
ClusterName=local
SlurmctldHost=$host
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmdSpoolDir=/var/spool/slurmd
StateSaveLocation=/var/spool/slurmctld
SlurmUser=root
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
NodeName=$host CPUs=$cpus RealMemory=20000 State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
    su -s /bin/sh munge -c /usr/sbin/munged
    /usr/sbin/slurmctld -c
    /usr/sbin/slurmd
    for _ in $(seq 1 30); do
        if sinfo -h -o '%T' 2>/dev/null | grep -q idle; then
            echo "slurm-single-node: up ($(sinfo -h -o '%P %a %D %T %N'))"
            return 0
        fi
        sleep 1
    done
    echo "slurm-single-node: the node did not come up idle:" >&2
    sinfo >&2 || true
    exit 1
}

case "$cmd" in
    start) start ;;
    stop) stop ;;
    *) echo "usage: $0 start|stop" >&2; exit 2 ;;
esac
