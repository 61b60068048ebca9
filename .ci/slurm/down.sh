#!/usr/bin/env bash
# Stop the single-node SLURM cluster started by up.sh (no systemd).
# Idempotent; leaves packages, munge key, MariaDB data and config in place so
# up.sh can start again quickly.  SLURM_DOWN_PURGE=1 also wipes slurm state
# (job queue, spool) AND the MariaDB datadir (accounting DB): both go together,
# because a fresh slurmctld restarts job ids at 1 and old sacct rows with the
# same ids would confuse `sacct -j` / submitit.  up.sh recreates both.
set -euo pipefail
[ "$(id -u)" = 0 ] || { echo "[slurm-down] must run as root" >&2; exit 1; }

say() { echo "[slurm-down] $*"; }

# stop NAME PIDFILE EXE : SIGTERM via pid file, fall back to exact-name match,
# wait up to 20 s, then SIGKILL.
stop() {
    local name=$1 pidfile=$2 exe=$3 pids=""
    if [ -s "$pidfile" ] && kill -0 "$(cat "$pidfile")" 2>/dev/null; then
        pids="$(cat "$pidfile")"
    fi
    # exact process-name match only (pgrep -x), never a pattern on full cmdlines
    pids="$pids $(pgrep -x "$exe" 2>/dev/null || true)"
    pids="$(tr ' ' '\n' <<<"$pids" | grep -E '^[0-9]+$' | sort -u | tr '\n' ' ' || true)"
    if [ -z "${pids// /}" ]; then
        say "$name not running"
        rm -f "$pidfile"
        return 0
    fi
    say "stopping $name (pid $pids)"
    kill -TERM $pids 2>/dev/null || true
    for _ in $(seq 1 40); do
        local alive=0
        for p in $pids; do kill -0 "$p" 2>/dev/null && alive=1; done
        [ "$alive" = 0 ] && break
        sleep 0.5
    done
    for p in $pids; do
        if kill -0 "$p" 2>/dev/null; then
            say "$name pid $p did not exit, SIGKILL"
            kill -KILL "$p" 2>/dev/null || true
        fi
    done
    rm -f "$pidfile"
}

# Jobs still running are killed with slurmd's stepds.
stop slurmd    /run/slurmd.pid    slurmd
for p in $(pgrep -x slurmstepd 2>/dev/null || true); do kill -KILL "$p" 2>/dev/null || true; done
stop slurmctld /run/slurmctld.pid slurmctld
stop slurmdbd  /run/slurmdbd.pid  slurmdbd
stop mariadb   /run/mysqld/mysqld.pid mariadbd
stop munged    /run/munge/munged.pid  munged
rm -f /run/munge/munge.socket.2 /run/munge/munge.socket.2.lock /run/mysqld/mysqld.sock

if [ "${SLURM_DOWN_PURGE:-0}" = 1 ]; then
    say "purging slurm state and accounting DB"
    rm -rf /var/spool/slurmctld/* /var/spool/slurmd/* /var/lib/mysql
fi
say "done"
