#!/usr/bin/env bash
# A single-node Slurm on this machine, for the tests and for trying `calibrate --runner slurm`.
#
#   scripts/slurm-local.sh start    # installs slurm-wlm + munge if missing, starts munged,
#                                   # slurmctld and slurmd; prints the SLURM_CONF to export
#   scripts/slurm-local.sh stop     # stops them by their pid files
#   scripts/slurm-local.sh status   # sinfo
#
# No systemd is needed: the daemons run with a config, state, spool, log and pid folders of
# their own under $FLUMECAL_SLURM_DIR (default /tmp/flumecal-slurm). One node, "localhost",
# with this machine's cores; no accounting. Every command that talks to this cluster needs
# SLURM_CONF=$FLUMECAL_SLURM_DIR/slurm.conf (the script prints it).
set -euo pipefail
DIR=${FLUMECAL_SLURM_DIR:-/tmp/flumecal-slurm}
CONF="$DIR/slurm.conf"
export SLURM_CONF="$CONF"

install() {
  if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    echo "installing slurm-wlm and munge (Debian packages)..." >&2
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q slurm-wlm munge >/dev/null 2>&1 ||
      { apt-get update -q >/dev/null && apt-get install -y -q slurm-wlm munge >/dev/null; }
  fi
}

write_config() {
  mkdir -p "$DIR"/{state,spool,log,run}
  local cpus
  cpus=$(nproc)
  cat > "$CONF" <<CONF
ClusterName=flumecal-local
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
ReturnToService=2
SchedulerType=sched/backfill
MaxArraySize=10001
MinJobAge=300
NodeName=localhost CPUs=$cpus State=UNKNOWN
PartitionName=debug Nodes=localhost Default=YES MaxTime=INFINITE State=UP OverSubscribe=NO
CONF
}

running() { # pid file, program name -> 0 when that program lives under that pid
  local pid
  [ -f "$1" ] || return 1
  pid=$(cat "$1")
  kill -0 "$pid" 2>/dev/null || return 1
  # a daemon killed with SIGKILL stays a zombie until its parent reaps it (here, maybe
  # never): kill -0 still succeeds on it, so a zombie counts as not running
  grep -q '^State:[[:space:]]*Z' "/proc/$pid/status" 2>/dev/null && return 1
  # a stale pid file may name a pid that another program has since taken
  [ -z "${2:-}" ] || grep -qx "$2" "/proc/$pid/comm" 2>/dev/null
}

start() {
  install
  write_config
  mkdir -p /run/munge /var/log/munge /var/lib/munge
  chown munge:munge /run/munge /var/log/munge /var/lib/munge 2>/dev/null || true
  if [ ! -f /etc/munge/munge.key ]; then
    /usr/sbin/mungekey --create >/dev/null 2>&1 || dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 2>/dev/null
    chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
  fi
  if ! running /run/munge/munged.pid munged; then
    runuser -u munge -- /usr/sbin/munged
  fi
  running "$DIR/run/slurmctld.pid" slurmctld || /usr/sbin/slurmctld
  running "$DIR/run/slurmd.pid" slurmd || /usr/sbin/slurmd
  # wait for the node to be idle (each sinfo bounded: without a controller it retries ~10 s)
  local deadline=$((SECONDS + 60))
  while [ "$SECONDS" -lt "$deadline" ]; do
    if timeout 5 sinfo -h -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
      echo "Slurm is up: export SLURM_CONF=$CONF"
      return 0
    fi
    sleep 0.5
  done
  echo "Slurm did not come up; see $DIR/log/" >&2
  sinfo >&2 || true
  return 1
}

stop() {
  for d in slurmd slurmctld; do
    if running "$DIR/run/$d.pid" "$d"; then
      kill "$(cat "$DIR/run/$d.pid")" || true
    fi
  done
  for _ in $(seq 1 40); do
    running "$DIR/run/slurmd.pid" slurmd || running "$DIR/run/slurmctld.pid" slurmctld || break
    sleep 0.25
  done
  echo "Slurm stopped (munged left running)"
}

case "${1:-}" in
  start) start ;;
  stop) stop ;;
  status) sinfo ;;
  *) echo "usage: $0 start|stop|status" >&2; exit 2 ;;
esac
