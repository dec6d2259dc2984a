#!/usr/bin/env bash
# A real single-node SLURM cluster on this machine, for tests and for trying the sbatch
# scripts by hand (Debian's slurm-wlm and munge; run as root):
#   single-node.sh start DIR    # config, state and logs in DIR; last line: export SLURM_CONF=...
#   single-node.sh stop DIR     # cancels every job, stops slurmd and slurmctld (not munged)
#   eval "$(services/slurm/single-node.sh start /tmp/slurm | tail -1)"
#   sbatch --wrap 'hostname'; squeue; scontrol show job -o JOBID
#
# The node is this machine: its CPUs and memory as `slurmd -C` reports them, one partition
# `debug`, and 2 fake GPUs (`--gres=gpu:N` gets CUDA_VISIBLE_DEVICES; the device files are
# /dev/null and /dev/zero, so nothing runs on them). No accounting: `sacct` does not work;
# finished jobs stay in `scontrol show job` for MinJobAge seconds.
# Environment: COPS_SLURMCTLD_PORT (16817), COPS_SLURMD_PORT (16818), COPS_SLURM_GPUS (2; 0 for
# none), COPS_SLURM_CRED_EXPIRE (10: seconds a requeued job waits before it starts again;
# SLURM's default is 120), COPS_SLURM_START_TIMEOUT (30 seconds for the node to be idle),
# COPS_SLURM_PROCTRACK (pgid, cgroup or linuxproc; see below).
#
# ProctrackType: pgid (the default) kills a job's whole process group, so a process whose
# parent died (the batch shell, on SIGTERM) goes with the job; linuxproc follows parent pids
# and loses such orphans, which then outlive a cancel or a requeue. cgroup (cgroup v1's freezer
# here) is what production clusters run: on scancel/requeue only the batch shell and each
# step's tasks get SIGTERM, not their children (they get SIGKILL after KillWait), whereas pgid
# sends SIGTERM to every process of the job. Its cgroups are named by node and job id, so two
# cgroup clusters on one machine (job ids from 1 each) must not run at the same time.
set -euo pipefail

PROG=single-node.sh
PATH="$PATH:/usr/sbin:/sbin"
INSTALL="apt-get install slurm-wlm munge"

die() {
    echo "$PROG: $*" >&2
    exit 1
}

usage() {
    echo "usage: $PROG start|stop DIR" >&2
    exit 2
}

[ $# -eq 2 ] || usage
ACTION=$1
[ -n "$2" ] || usage
DIR=$(realpath -m -- "$2")
CONF="$DIR/slurm.conf"

CTLD_PORT=${COPS_SLURMCTLD_PORT:-16817}
SLURMD_PORT=${COPS_SLURMD_PORT:-16818}
GPUS=${COPS_SLURM_GPUS:-2}
CRED_EXPIRE=${COPS_SLURM_CRED_EXPIRE:-10}
START_TIMEOUT=${COPS_SLURM_START_TIMEOUT:-30}
PROCTRACK=${COPS_SLURM_PROCTRACK:-pgid}
whole() { [[ $2 =~ ^[0-9]+$ ]] || die "$1 must be a whole number, not '$2'"; }
whole COPS_SLURMCTLD_PORT "$CTLD_PORT"
whole COPS_SLURMD_PORT "$SLURMD_PORT"
whole COPS_SLURM_GPUS "$GPUS"
whole COPS_SLURM_CRED_EXPIRE "$CRED_EXPIRE"
whole COPS_SLURM_START_TIMEOUT "$START_TIMEOUT"
case $PROCTRACK in
    pgid | linuxproc | cgroup) ;;
    *) die "COPS_SLURM_PROCTRACK must be pgid, linuxproc or cgroup, not '$PROCTRACK'" ;;
esac

# The pid in DIR/NAME.pid if that process is alive and is NAME (not a reused pid), else nothing.
live_pid() {
    local file="$DIR/$1.pid" pid
    [ -f "$file" ] || return 0
    pid=$(tr -dc 0-9 <"$file")
    if [ -n "$pid" ] && [ "$(cat "/proc/$pid/comm" 2>/dev/null)" = "$1" ]; then
        echo "$pid"
    fi
}

# Waits up to $2 seconds for process $1 to be gone; non-zero if it is still there.
wait_gone() {
    local pid=$1 tenths=$(($2 * 10))
    while kill -0 "$pid" 2>/dev/null; do
        [ "$tenths" -gt 0 ] || return 1
        sleep 0.1
        tenths=$((tenths - 1))
    done
}

port_in_use() {
    ss -Hltn "sport = :$1" 2>/dev/null | grep -q .
}

munge_works() {
    munge -n 2>/dev/null | unmunge >/dev/null 2>&1
}

ensure_munged() {
    munge_works && return 0
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        if command -v mungekey >/dev/null; then
            mungekey --create --keyfile=/etc/munge/munge.key >/dev/null 2>&1 ||
                die "mungekey --create failed"
        else
            dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none ||
                die "could not create /etc/munge/munge.key"
        fi
        chmod 400 /etc/munge/munge.key
        if id munge >/dev/null 2>&1; then chown munge:munge /etc/munge/munge.key; fi
    fi
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    # --force: munged refuses to run as root (or with lax permissions) without it.
    munged --force >/dev/null 2>&1 || die "munged --force failed (see /var/log/munge/munged.log)"
    local i
    for i in $(seq 50); do
        munge_works && return 0
        sleep 0.1
    done
    die "munged is running but munge -n | unmunge fails (see /var/log/munge/munged.log)"
}

# NAME=VALUE pairs of `slurmd -C` (the node's hardware), one per line.
hardware() {
    slurmd -C 2>/dev/null | head -1 | tr ' ' '\n' | grep '='
}

write_conf() {
    local host=$1 hw cpus boards sockets cores threads mem gres_node="" gres_types=""
    hw=$(hardware) || die "slurmd -C failed"
    field() { sed -n "s/^$1=//p" <<<"$hw"; }
    cpus=$(field CPUs) boards=$(field Boards) sockets=$(field SocketsPerBoard)
    cores=$(field CoresPerSocket) threads=$(field ThreadsPerCore) mem=$(field RealMemory)
    [ -n "$cpus" ] && [ -n "$mem" ] || die "could not read CPUs and RealMemory from slurmd -C"
    # A little under what slurmd reports, else a node whose free memory dips is drained.
    mem=$((mem * 95 / 100))

    rm -f "$DIR/cgroup.conf"
    if [ "$PROCTRACK" = cgroup ]; then
        # Only proctrack (the freezer); nothing constrained.
        printf '%s\n' ConstrainCores=no ConstrainRAMSpace=no ConstrainDevices=no >"$DIR/cgroup.conf"
        if [ -d /sys/fs/cgroup/freezer ]; then echo CgroupPlugin=cgroup/v1 >>"$DIR/cgroup.conf"; fi
    fi

    rm -f "$DIR/gres.conf"
    if [ "$GPUS" -gt 0 ]; then
        # Fake GPUs: any character device will do without cgroup device confinement; the gpu
        # plugin sets CUDA_VISIBLE_DEVICES to the indices of the files it allocated.
        local devices=(/dev/null /dev/zero /dev/full /dev/random /dev/urandom /dev/tty)
        [ "$GPUS" -le ${#devices[@]} ] || die "COPS_SLURM_GPUS=$GPUS: at most ${#devices[@]}"
        local i
        for ((i = 0; i < GPUS; i++)); do
            [ -c "${devices[$i]}" ] || die "${devices[$i]} is not a character device (fake GPU $i)"
        done
        {
            echo "AutoDetect=off"
            for ((i = 0; i < GPUS; i++)); do
                echo "NodeName=$host Name=gpu File=${devices[$i]}"
            done
        } >"$DIR/gres.conf"
        gres_types="GresTypes=gpu"
        gres_node="Gres=gpu:$GPUS"
    fi

    cat >"$CONF" <<EOF
# Written by services/slurm/single-node.sh: a single-node cluster on $host.
ClusterName=cops
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
AuthType=auth/munge
AuthInfo=cred_expire=$CRED_EXPIRE
CredType=cred/munge
ProctrackType=proctrack/$PROCTRACK
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
# The main scheduling loop every second (default 60): a requeued job's BeginTime passing is no
# event, so it would wait for the next periodic pass (backfill's passes skip an idle queue).
SchedulerParameters=sched_interval=1
MailProg=/bin/true
$gres_types
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/slurmctld.log
SlurmdLogFile=$DIR/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
ReturnToService=2
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MinJobAge=600
KillWait=10
InactiveLimit=0
SlurmdTimeout=300
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus Boards=${boards:-1} SocketsPerBoard=${sockets:-1} CoresPerSocket=${cores:-$cpus} ThreadsPerCore=${threads:-1} RealMemory=$mem $gres_node State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
}

node_state() {
    SLURM_CONF=$CONF sinfo -h -N -n "$1" -o %T 2>/dev/null | head -1
}

# Kills the daemons of this cluster (start's cleanup after a failure).
kill_daemons() {
    local pid
    for pid in $(live_pid slurmd) $(live_pid slurmctld); do
        kill -TERM "$pid" 2>/dev/null || true
        wait_gone "$pid" 10 || kill -KILL "$pid" 2>/dev/null || true
    done
}

start() {
    [ "$(id -u)" -eq 0 ] || die "must run as root (slurmd runs jobs as their users)"
    local bin
    for bin in slurmctld slurmd sinfo sbatch squeue scontrol scancel munged munge unmunge; do
        command -v "$bin" >/dev/null || die "$bin not found: $INSTALL"
    done
    if [ -n "$(live_pid slurmctld)$(live_pid slurmd)" ]; then
        die "a cluster is already running in $DIR: $PROG stop $DIR"
    fi
    local port
    for port in "$CTLD_PORT" "$SLURMD_PORT"; do
        if port_in_use "$port"; then
            die "port $port is in use (another cluster? set COPS_SLURMCTLD_PORT/COPS_SLURMD_PORT)"
        fi
    done
    ensure_munged

    local host
    host=$(hostname -s)
    mkdir -p "$DIR/state" "$DIR/spool"
    # A fresh controller state: no jobs or node states left from an earlier run in DIR (whose
    # logs are kept as *.log.old).
    rm -rf "${DIR:?}/state/"* "${DIR:?}/spool/"*
    local log
    for log in slurmctld slurmd; do
        if [ -f "$DIR/$log.log" ]; then mv -f "$DIR/$log.log" "$DIR/$log.log.old"; fi
    done
    write_conf "$host"

    # -i: ignore (and start without) any state; slurmctld forks into the background.
    slurmctld -i -f "$CONF" ||
        { kill_daemons; die "slurmctld failed to start (see $DIR/slurmctld.log)"; }
    slurmd -f "$CONF" ||
        { kill_daemons; die "slurmd failed to start (see $DIR/slurmd.log)"; }

    local state="" tenths=$((START_TIMEOUT * 10))
    while :; do
        state=$(node_state "$host")
        case $state in
            idle | mixed | allocated) break ;;
        esac
        if [ "$tenths" -le 0 ]; then
            kill_daemons
            die "node $host not idle after ${START_TIMEOUT}s (state: ${state:-none});" \
                "see $DIR/slurmctld.log and $DIR/slurmd.log"
        fi
        sleep 0.2
        tenths=$((tenths - 2))
    done
    echo "SLURM cluster $host up: ctld port $CTLD_PORT, slurmd port $SLURMD_PORT, $DIR"
    echo "export SLURM_CONF=$CONF"
}

stop() {
    local ctld slurmd_pid ids
    ctld=$(live_pid slurmctld)
    slurmd_pid=$(live_pid slurmd)
    if [ -z "$ctld$slurmd_pid" ]; then
        echo "no SLURM cluster running in $DIR"
        return 0
    fi
    export SLURM_CONF=$CONF
    if [ -n "$ctld" ] && [ -n "$slurmd_pid" ]; then
        # Every job (an array by its array job id), then wait for their processes to go: a
        # stopped slurmd would leave its slurmstepd and their jobs running.
        ids=$(squeue -h -o %F 2>/dev/null | sort -u) || ids=""
        if [ -n "$ids" ]; then
            # shellcheck disable=SC2086 # one word per job id
            scancel $ids 2>/dev/null || true
        fi
        local tenths=300 # KillWait (10 s) past SIGTERM, then SIGKILL; some margin
        while [ "$tenths" -gt 0 ] &&
            squeue -h -t RUNNING,COMPLETING,SUSPENDED,CONFIGURING -o %i 2>/dev/null | grep -q .; do
            sleep 0.1
            tenths=$((tenths - 1))
        done
    fi
    local pid
    for pid in $slurmd_pid $ctld; do
        kill -TERM "$pid" 2>/dev/null || true
    done
    for pid in $slurmd_pid $ctld; do
        if ! wait_gone "$pid" 20; then
            kill -KILL "$pid" 2>/dev/null || true
            wait_gone "$pid" 5 || die "process $pid would not die"
        fi
    done
    echo "SLURM cluster in $DIR stopped"
}

case $ACTION in
    start) start ;;
    stop) stop ;;
    *) usage ;;
esac
