#!/usr/bin/env bash
# Bring up a real single-node SLURM cluster (slurmctld + slurmd + slurmdbd,
# munge, MariaDB) on this machine, without systemd.  Run as root.
# Idempotent: daemons already running are left alone; safe to re-run after
# down.sh.  Exits non-zero with a message if the cluster cannot come up.
#
#   bash .ci/slurm/up.sh            # install (if needed), configure, start
#   SLURM_UP_TIMEOUT=90 bash .ci/slurm/up.sh
#
# Layout: config in /etc/slurm, state in /var/spool/slurm{ctld,d},
# logs in /var/log/slurm, pid files in /run.
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
CLUSTER="${SLURM_CLUSTER_NAME:-ci}"
ACCOUNT="${SLURM_CI_ACCOUNT:-ci}"
TIMEOUT="${SLURM_UP_TIMEOUT:-90}"
DB_PASS="${SLURM_DB_PASS:-slurmci}"
LOGDIR=/var/log/slurm
T0=$(date +%s)

say() { echo "[slurm-up +$(( $(date +%s) - T0 ))s] $*"; }
die() {
    echo "[slurm-up] ERROR: $*" >&2
    for f in "$LOGDIR"/slurmctld.log "$LOGDIR"/slurmd.log "$LOGDIR"/slurmdbd.log /var/log/munge/munged.log /var/log/mysql/mariadb.err; do
        [ -f "$f" ] && { echo "---- tail $f" >&2; tail -n 15 "$f" >&2; }
    done
    exit 1
}
[ "$(id -u)" = 0 ] || die "must run as root"

# pid_alive PIDFILE -> 0 if the pid in PIDFILE is a live process
pid_alive() { [ -s "$1" ] && kill -0 "$(cat "$1")" 2>/dev/null; }

# wait_for SECONDS DESCRIPTION CMD... : poll CMD every 0.5 s
wait_for() {
    local secs=$1 what=$2; shift 2
    local end=$(( $(date +%s) + secs ))
    until "$@" >/dev/null 2>&1; do
        [ "$(date +%s)" -lt "$end" ] || die "timed out after ${secs}s waiting for: $what"
        sleep 0.5
    done
}

# ---------------------------------------------------------------- packages
PKGS=(slurmctld slurmd slurm-client slurmdbd munge mariadb-server)
missing=()
for p in "${PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    say "installing: ${missing[*]}"
    # Keep package postinsts from starting daemons (we start them ourselves).
    made_policy=0
    if [ ! -e /usr/sbin/policy-rc.d ]; then
        printf '#!/bin/sh\nexit 101\n' > /usr/sbin/policy-rc.d
        chmod +x /usr/sbin/policy-rc.d
        made_policy=1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq || die "apt-get update failed"
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/tmp/slurm-apt.log 2>&1 \
        || { tail -n 30 /tmp/slurm-apt.log >&2; die "apt-get install failed"; }
    [ "$made_policy" = 1 ] && rm -f /usr/sbin/policy-rc.d
    say "packages installed"
else
    say "packages already installed"
fi

getent passwd slurm >/dev/null || useradd --system --no-create-home --shell /usr/sbin/nologin slurm
getent passwd munge >/dev/null || die "munge user missing (munge package broken?)"
getent passwd mysql >/dev/null || die "mysql user missing (mariadb-server package broken?)"

# ---------------------------------------------------------------- munge
install -d -o munge -g munge -m 0700 /etc/munge /var/lib/munge /var/log/munge
install -d -o munge -g munge -m 0755 /run/munge
if [ ! -s /etc/munge/munge.key ]; then
    say "creating munge key"
    if command -v mungekey >/dev/null; then
        mungekey --create --keyfile=/etc/munge/munge.key --force
    else
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
    fi
fi
chown munge:munge /etc/munge/munge.key
chmod 0400 /etc/munge/munge.key
if ! pid_alive /run/munge/munged.pid; then
    rm -f /run/munge/munge.socket.2 /run/munge/munge.socket.2.lock /run/munge/munged.pid
    say "starting munged"
    runuser -u munge -- /usr/sbin/munged --pid-file=/run/munge/munged.pid </dev/null >/dev/null 2>&1 \
        || die "munged failed to start"
fi
wait_for 15 "munge round trip" bash -c 'munge -n | unmunge'

# ---------------------------------------------------------------- MariaDB
MYSOCK=/run/mysqld/mysqld.sock
install -d -o mysql -g mysql -m 0755 /run/mysqld
install -d -o slurm -g slurm -m 0755 "$LOGDIR"
install -d -o mysql -g adm -m 0750 /var/log/mysql
if [ ! -d /var/lib/mysql/mysql ]; then
    say "initialising MariaDB datadir"
    mariadb-install-db --user=mysql --datadir=/var/lib/mysql --skip-test-db >/tmp/slurm-mariadb-install.log 2>&1 \
        || { cat /tmp/slurm-mariadb-install.log >&2; die "mariadb-install-db failed"; }
fi
if ! pid_alive /run/mysqld/mysqld.pid; then
    say "starting MariaDB (socket $MYSOCK, no TCP)"
    # Detach fully so the caller's stdout pipe is not held open.
    setsid /usr/sbin/mariadbd --user=mysql --datadir=/var/lib/mysql \
        --socket="$MYSOCK" --pid-file=/run/mysqld/mysqld.pid --skip-networking \
        --innodb-buffer-pool-size=128M --innodb-lock-wait-timeout=900 \
        --log-error=/var/log/mysql/mariadb.err </dev/null >/dev/null 2>&1 &
fi
wait_for 60 "MariaDB socket" mariadb --socket="$MYSOCK" -uroot -e 'SELECT 1'
mariadb --socket="$MYSOCK" -uroot <<SQL || die "could not create slurm DB/user"
CREATE DATABASE IF NOT EXISTS slurm_acct_db;
CREATE USER IF NOT EXISTS 'slurm'@'localhost' IDENTIFIED BY '${DB_PASS}';
ALTER USER 'slurm'@'localhost' IDENTIFIED BY '${DB_PASS}';
GRANT ALL ON slurm_acct_db.* TO 'slurm'@'localhost';
FLUSH PRIVILEGES;
SQL

# ---------------------------------------------------------------- config
install -d -m 0755 /etc/slurm
install -d -o slurm -g slurm -m 0755 /var/spool/slurmctld
install -d -o root -g root -m 0755 /var/spool/slurmd

NODELINE="$(slurmd -C | head -n 1)"
case "$NODELINE" in NodeName=*) ;; *) die "slurmd -C gave no NodeName line: $NODELINE";; esac
NODENAME="$(sed -n 's/^NodeName=\([^ ]*\).*/\1/p' <<<"$NODELINE")"
# Node is reached on loopback, whatever the hostname resolves to.
export CLUSTER NODENAME
export NODELINE="$NODELINE NodeAddr=127.0.0.1 State=UNKNOWN"
export DB_PASS LOGDIR
render() { # template -> dest, substituting @VARS@
    sed -e "s|@CLUSTER@|$CLUSTER|g" -e "s|@NODENAME@|$NODENAME|g" \
        -e "s|@NODELINE@|$NODELINE|g" -e "s|@DB_PASS@|$DB_PASS|g" \
        -e "s|@LOGDIR@|$LOGDIR|g" -e "s|@MYSOCK@|$MYSOCK|g" "$1" > "$2.tmp"
    mv "$2.tmp" "$2"
}
old_sum="$({ cat /etc/slurm/slurm.conf /etc/slurm/slurmdbd.conf 2>/dev/null || true; } | md5sum)"
render "$HERE/slurm.conf.in" /etc/slurm/slurm.conf
chmod 0644 /etc/slurm/slurm.conf
render "$HERE/slurmdbd.conf.in" /etc/slurm/slurmdbd.conf
chown slurm:slurm /etc/slurm/slurmdbd.conf
chmod 0600 /etc/slurm/slurmdbd.conf
say "wrote /etc/slurm/slurm.conf ($NODELINE)"
conf_changed=0
[ "$old_sum" = "$(cat /etc/slurm/slurm.conf /etc/slurm/slurmdbd.conf | md5sum)" ] || conf_changed=1

# ---------------------------------------------------------------- slurmdbd
if ! pid_alive /run/slurmdbd.pid; then
    say "starting slurmdbd"
    slurmdbd </dev/null >/dev/null 2>&1 || die "slurmdbd failed to start"
fi
wait_for 60 "slurmdbd (sacctmgr show cluster)" sacctmgr -n show cluster
if ! sacctmgr -n -P show cluster format=cluster | grep -qx "$CLUSTER"; then
    say "registering cluster $CLUSTER"
    sacctmgr -i add cluster "$CLUSTER" >/dev/null || die "sacctmgr add cluster failed"
fi
if ! sacctmgr -n -P show account format=account | grep -qx "$ACCOUNT"; then
    sacctmgr -i add account "$ACCOUNT" Cluster="$CLUSTER" Description=ci Organization=ci >/dev/null \
        || die "sacctmgr add account failed"
fi
for u in root ${SUDO_USER:-}; do
    if ! sacctmgr -n -P show assoc where user="$u" account="$ACCOUNT" format=user | grep -qx "$u"; then
        sacctmgr -i add user "$u" Account="$ACCOUNT" DefaultAccount="$ACCOUNT" >/dev/null \
            || die "sacctmgr add user $u failed"
    fi
done

# ---------------------------------------------------------------- slurmctld / slurmd
if ! pid_alive /run/slurmctld.pid; then
    say "starting slurmctld"
    slurmctld </dev/null >/dev/null 2>&1 || die "slurmctld failed to start"
fi
wait_for 30 "slurmctld (scontrol ping)" bash -c 'scontrol ping | grep -q UP'
if [ "$conf_changed" = 1 ] && pid_alive /run/slurmd.pid; then
    say "config changed while running: scontrol reconfigure"
    scontrol reconfigure || die "scontrol reconfigure failed"
fi
if ! pid_alive /run/slurmd.pid; then
    say "starting slurmd"
    slurmd </dev/null >/dev/null 2>&1 || die "slurmd failed to start"
fi

node_ready() {
    local st
    st="$(sinfo -h -n "$NODENAME" -o '%T' 2>/dev/null | head -n1)"
    case "$st" in
        idle|mixed|allocated) return 0 ;;
        drain*|down*|fail*) scontrol update NodeName="$NODENAME" State=RESUME >/dev/null 2>&1 || true; return 1 ;;
        *) return 1 ;;
    esac
}
wait_for "$TIMEOUT" "node $NODENAME idle in sinfo" node_ready
wait_for 30 "sacct" sacct -n -a -S now-1minute

say "SLURM cluster '$CLUSTER' is up in $(( $(date +%s) - T0 ))s"
sinfo
echo "slurm $(sinfo -V | awk '{print $2}'); logs in $LOGDIR; config /etc/slurm"
