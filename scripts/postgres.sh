#!/usr/bin/env bash
# A throwaway local PostgreSQL server for tests (never the system cluster):
#   scripts/postgres.sh start DIR PORT   initdb into DIR, listen on 127.0.0.1:PORT, print the URL
#   scripts/postgres.sh stop DIR         stop the server of DIR (pg_ctl, by its own postmaster.pid)
# As root the server runs as the 'postgres' user (PostgreSQL refuses root); DIR is handed to it.
# Database 'racer', user 'racer', trust authentication on loopback only.
set -euo pipefail
cmd="${1:?usage: postgres.sh start DIR PORT | stop DIR}"
dir="${2:?give the data folder}"
bin="$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)"
if [ -z "$bin" ]; then
    echo "postgres.sh: no PostgreSQL server installed; run scripts/setup.sh (it installs Debian's postgresql)" >&2
    exit 1
fi
as_owner() {
    if [ "$(id -u)" -eq 0 ]; then runuser -u postgres -- "$@"; else "$@"; fi
}
case "$cmd" in
start)
    port="${3:?give the port}"
    mkdir -p "$dir"
    [ "$(id -u)" -eq 0 ] && chown postgres: "$dir"
    if [ ! -f "$dir/data/PG_VERSION" ]; then
        as_owner "$bin/initdb" -D "$dir/data" -U racer --auth=trust -E UTF8 >"$dir/initdb.log"
    fi
    as_owner "$bin/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
        -o "-c listen_addresses=127.0.0.1 -c port=$port -c unix_socket_directories=$dir -c fsync=off" start >/dev/null
    as_owner "$bin/createdb" -h 127.0.0.1 -p "$port" -U racer racer 2>/dev/null || true
    echo "postgresql://racer@127.0.0.1:$port/racer"
    ;;
stop)
    [ -f "$dir/data/postmaster.pid" ] && as_owner "$bin/pg_ctl" -D "$dir/data" -m fast -w stop >/dev/null
    ;;
*)
    echo "postgres.sh: unknown command '$cmd' (start or stop)" >&2
    exit 2
    ;;
esac
