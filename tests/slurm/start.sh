#!/usr/bin/env bash
# Starts a real single-node Slurm (Debian's slurm-wlm + munge) on this machine for the
# executor tests: `tests/slurm/start.sh` installs the packages if missing, writes its config
# under $FLYWHEEL_SLURM_DIR (default /tmp/flywheel-slurm), starts munged, slurmctld and slurmd
# as root without systemd, and waits until the node takes jobs. `tests/slurm/stop.sh` ends it.
# Facts it relies on: RealMemory must not exceed `slurmd -C`'s; with no slurmdbd there is no
# sacct (flywheel polls squeue and scontrol); in a container there are no cgroups to track jobs
# with, so processes are tracked by parent (proctrack/linuxproc).
set -euo pipefail
dir=${FLYWHEEL_SLURM_DIR:-/tmp/flywheel-slurm}

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  echo "tests/slurm/start.sh: installing slurmctld, slurmd, slurm-client and munge (Debian)" >&2
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurmctld slurmd slurm-client munge >/dev/null
fi

if scontrol ping 2>/dev/null | grep -q UP && sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
  echo "tests/slurm/start.sh: slurm already up" >&2
  exit 0
fi

mkdir -p "$dir"/{state,spool,log}
host=$(hostname -s)
cpus=$(nproc)
mem=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
mem=$(( mem * 9 / 10 ))

# munge: a key readable by munge only, its socket dir owned by munge.
mkdir -p /etc/munge /run/munge /var/lib/munge /var/log/munge
if [ ! -s /etc/munge/munge.key ]; then
  dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
fi
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge
chmod 0400 /etc/munge/munge.key
chmod 0755 /run/munge
if ! pgrep -x munged >/dev/null; then
  runuser -u munge -- /usr/sbin/munged
fi

mkdir -p /etc/slurm
cat > /etc/slurm/slurm.conf <<CONF
ClusterName=flywheel
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
# Test jobs start soon after submission (Slurm delays batch jobs up to 3 s and runs its main
# loop at most every 2 s by default, for clusters that take thousands of jobs a minute).
SchedulerParameters=sched_min_interval=100000,batch_sched_delay=0
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
MpiDefault=none
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
MinJobAge=300
KillWait=5
Waittime=0
NodeName=$host CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP OverSubscribe=FORCE:4
CONF

pgrep -x slurmctld >/dev/null || /usr/sbin/slurmctld
pgrep -x slurmd >/dev/null || /usr/sbin/slurmd

for _ in $(seq 1 60); do
  if sinfo -h -o %T 2>/dev/null | grep -qE '^(idle|mixed|allocated)'; then
    echo "tests/slurm/start.sh: slurm up on $host ($cpus CPUs, ${mem} MB)" >&2
    exit 0
  fi
  sleep 0.5
done
echo "tests/slurm/start.sh: slurm did not come up; its logs:" >&2
tail -n 20 "$dir"/log/*.log >&2 || true
exit 1
