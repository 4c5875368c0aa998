#!/usr/bin/env bash
# Installs Slurm and munge from the distribution's packages (Debian/Ubuntu: slurm-wlm, munge)
# and starts a single-node cluster on this machine: munged, slurmctld and slurmd, one node with
# this machine's CPUs and memory, one partition `debug`, task requeue allowed. For trying
# `faultmargin campaign submit --slurm` and for tests/campaign_slurm.rs; not for production.
#
# Usage (as root): scripts/slurm-single-node.sh          install if needed, configure, start
#                  scripts/slurm-single-node.sh stop     stop the three daemons
set -euo pipefail

conf_dir=/etc/slurm
state_dir=/var/spool/slurmctld
node_dir=/var/spool/slurmd
log_dir=/var/log/slurm

# The daemons this script started, by their pid files.
stop() {
  for f in /run/slurmd.pid /run/slurmctld.pid /run/munge/munged.pid; do
    if [ -s "$f" ]; then
      kill "$(cat "$f")" 2>/dev/null || true
      rm -f "$f"
    fi
  done
}

if [ "${1:-}" = "stop" ]; then
  stop
  exit 0
fi

if [ "$(id -u)" -ne 0 ]; then
  echo "slurm-single-node: run as root (it installs packages and starts daemons)" >&2
  exit 2
fi

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq slurm-wlm munge
fi

host="$(hostname -s)"
cpus="$(nproc)"
# slurmd refuses a node that claims more memory than it has: leave some to the system.
mem_mb="$(awk '/MemTotal/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)"

mkdir -p "$conf_dir" "$state_dir" "$node_dir" "$log_dir" /run/munge /var/lib/munge /var/log/munge /etc/munge
if [ ! -s /etc/munge/munge.key ]; then
  dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
fi
chown -R munge:munge /etc/munge /var/lib/munge /var/log/munge /run/munge 2>/dev/null || true
chmod 0700 /etc/munge /var/lib/munge /var/log/munge
chmod 0400 /etc/munge/munge.key
chmod 0755 /run/munge

cat > "$conf_dir/slurm.conf" <<EOF
ClusterName=faultmargin
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state_dir
SlurmdSpoolDir=$node_dir
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=$log_dir/slurmctld.log
SlurmdLogFile=$log_dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SwitchType=switch/none
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
JobRequeue=1
KillWait=30
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
# No cgroup.conf: the linuxproc tracker and no task plugin need no cgroup of their own, and
# Slurm 22.05 has no `CgroupPlugin=disabled` (slurmd refuses it).

stop
sleep 1
runuser -u munge -- /usr/sbin/munged --force 2>/dev/null || /usr/sbin/munged --force
/usr/sbin/slurmctld -i
/usr/sbin/slurmd

# Wait for the node to be idle.
for _ in $(seq 1 60); do
  state="$(sinfo -h -n "$host" -o %t 2>/dev/null || true)"
  case "$state" in
    idle*|mix*) echo "slurm-single-node: node $host up ($cpus CPUs, $mem_mb MB), partition debug"; exit 0 ;;
    down*|drain*) scontrol update nodename="$host" state=resume 2>/dev/null || true ;;
  esac
  sleep 1
done
echo "slurm-single-node: the node did not come up; see $log_dir/slurmctld.log and slurmd.log" >&2
sinfo >&2 || true
exit 1
