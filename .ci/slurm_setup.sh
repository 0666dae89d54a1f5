#!/usr/bin/env bash
# CI: a real Slurm cluster on loopback for the `slurm` integration tests (tests/integration/
# test_slurm_grid.py, test_slurm_multinode.py), as measured in the notes on Debian's Slurm 22.05: munged, slurmctld and two
# slurmd "nodes" (node1, node2: DCLPP_SLURM_CPUS each, default 4) on this host.
#
#   .ci/slurm_setup.sh start DIR   installs slurm + munge with apt where missing, writes DIR/slurm.conf
#                                  (free ports, its own munge socket and key), starts the daemons,
#                                  waits until both nodes are idle; prints `export SLURM_CONF=...`
#   .ci/slurm_setup.sh stop DIR    stops what `start` started, by the pid files in DIR
#
# Nothing here touches /etc/slurm or the system's munged: every file, socket and pid is under DIR.
# There are no cgroups here, so Slurm neither binds nor counts CPUs (task/none, linuxproc, no
# accounting): jobs share the cores with whatever else runs, at the niceness `start` ran at.
set -euo pipefail
took() { echo "ci: $1 took $(( $(date +%s) - $2 )) s" >&2; }
usage() { echo "usage: $0 start|stop DIR" >&2; exit 2; }
[ $# -eq 2 ] || usage
action=$1
dir=$(realpath -m "$2")

stop_pidfile() {  # SIGTERM, then SIGKILL after 10 s, of the process in pid file $1
    local pidfile=$1 pid
    [ -s "$pidfile" ] || return 0
    pid=$(cat "$pidfile")
    kill "$pid" 2>/dev/null || { rm -f "$pidfile"; return 0; }
    for _ in $(seq 50); do
        kill -0 "$pid" 2>/dev/null || break
        sleep 0.2
    done
    kill -9 "$pid" 2>/dev/null || true
    rm -f "$pidfile"
}

if [ "$action" = stop ]; then
    # Jobs first (their processes are the slurmds' children), then the daemons.
    if [ -f "$dir/slurm.conf" ] && [ -s "$dir/slurmctld.pid" ]; then
        SLURM_CONF="$dir/slurm.conf" timeout 20 scancel --full --quiet --user="$(id -un)" 2>/dev/null || true
        sleep 1
    fi
    for pidfile in "$dir"/slurmd.*.pid "$dir/slurmctld.pid" "$dir/munge/munged.pid"; do
        stop_pidfile "$pidfile"
    done
    echo "ci: slurm daemons in $dir stopped" >&2
    exit 0
fi
[ "$action" = start ] || usage

t0=$(date +%s)
missing=()
for pair in slurmctld:slurmctld slurmd:slurmd sbatch:slurm-client munged:munge; do
    command -v "${pair%%:*}" >/dev/null || missing+=("${pair#*:}")
done
if [ ${#missing[@]} -gt 0 ]; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null 2>&1 || {
        apt-get update -q >/dev/null
        apt-get install -y -q --no-install-recommends "${missing[@]}" >/dev/null
    }
    took "apt-get install ${missing[*]}" "$t0"
fi

t0=$(date +%s)
mkdir -p "$dir"/{state,log,munge,d/node1,d/node2}
chmod 755 "$dir"
if [ ! -s "$dir/munge/munge.key" ]; then
    dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
fi
chown -R munge: "$dir/munge"
chmod 755 "$dir/munge"
chmod 400 "$dir/munge/munge.key"
socket="$dir/munge/munge.socket"
su -s /bin/sh munge -c "munged --socket='$socket' --key-file='$dir/munge/munge.key' \
    --pid-file='$dir/munge/munged.pid' --log-file='$dir/munge/munged.log' \
    --seed-file='$dir/munge/munged.seed'"

cpus=${DCLPP_SLURM_CPUS:-4}
read -r ctld_port node1_port node2_port < <(python3 - <<'EOF'
import socket
socks = [socket.socket() for _ in range(3)]
for s in socks:
    s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in socks))
EOF
)
cat >"$dir/slurm.conf" <<EOF
ClusterName=dclpp-ci
SlurmctldHost=localhost
SlurmctldPort=$ctld_port
SlurmUser=root
SlurmdUser=root
MailProg=/bin/true
AuthType=auth/munge
AuthInfo=socket=$socket
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/d/%n
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.%n.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.%n.log
PlugStackConfig=$dir/plugstack.conf
# No cgroups here: no CPU binding, no process accounting (they would fight the other processes).
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
ReturnToService=2
# Each "node" declares DCLPP_SLURM_CPUS CPUs (default 4) whatever the host has: nothing binds them.
SlurmdParameters=config_overrides
SchedulerType=sched/backfill
# Time between a job's SIGTERM and its SIGKILL: the learner's final checkpoint goes in it.
KillWait=60
NodeName=node1 NodeHostname=localhost NodeAddr=127.0.0.1 Port=$node1_port CPUs=$cpus RealMemory=2000
NodeName=node2 NodeHostname=localhost NodeAddr=127.0.0.1 Port=$node2_port CPUs=$cpus RealMemory=2000
PartitionName=debug Nodes=node[1-2] Default=YES MaxTime=INFINITE State=UP
EOF
: >"$dir/plugstack.conf"
export SLURM_CONF="$dir/slurm.conf"
slurmctld
slurmd -N node1
slurmd -N node2
for _ in $(seq 60); do
    idle=$(sinfo -h -N -t idle -o %N 2>/dev/null | wc -l || true)
    [ "$idle" -ge 2 ] && break
    sleep 0.5
done
if [ "${idle:-0}" -lt 2 ]; then
    tail -n 20 "$dir"/log/*.log >&2 || true
    echo "ci: the slurm nodes did not come up (see $dir/log)" >&2
    exit 1
fi
took "starting munged, slurmctld and 2 slurmd on loopback" "$t0"
echo "export SLURM_CONF=$dir/slurm.conf"
