#!/usr/bin/env bash
# A throwaway PostgreSQL cluster on 127.0.0.1 for tests, the soak benchmark and a laptop sweep.
#
#   scripts/pg_local.sh start    # initdb (once) + start; writes $PG_LOCAL_DIR/env
#   . "$PG_LOCAL_DIR/env"        # exports SWIFTTRACK_TEST_PG, PGPASSWORD, PG_LOCAL_* (below)
#   scripts/pg_local.sh status
#   scripts/pg_local.sh stop     # stop the server (keeps the data folder)
#   scripts/pg_local.sh destroy  # stop and delete the data folder
#
# Settings (environment):
#   PG_LOCAL_DIR       cluster folder, default /tmp/swifttrack-pg-$(id -un)
#   PG_LOCAL_PORT      TCP port on 127.0.0.1, default: a free port picked at first start
#   PG_LOCAL_USER      login role (CREATEDB, not superuser), default swifttrack
#   PG_LOCAL_DB        database owned by that role, default swifttrack
#   PG_LOCAL_PASSWORD  its password, default: random, kept in $PG_LOCAL_DIR/password (mode 600)
#   PG_BIN             folder of initdb/pg_ctl, default the newest /usr/lib/postgresql/*/bin
#   PG_LOCAL_LISTEN    address to listen on, default 127.0.0.1 (loopback only). Only when
#                      told: e.g. the head node's cluster address, with PG_LOCAL_ALLOW_CIDR
#   PG_LOCAL_ALLOW_CIDR  extra client network allowed by pg_hba.conf (scram-sha-256), e.g.
#                      10.0.0.0/16; default none
#
# The server listens on 127.0.0.1 only (listen_addresses), TCP logins need the password
# (scram-sha-256), the Unix socket lives in the cluster folder. Run as root, the cluster is
# owned by and runs as the `postgres` system user (PostgreSQL refuses to run as root).
# Nothing here prints the password: the DSN goes to the env file only.
set -euo pipefail

cmd="${1:-start}"
PG_LOCAL_DIR="${PG_LOCAL_DIR:-/tmp/swifttrack-pg-$(id -un)}"
PG_LOCAL_USER="${PG_LOCAL_USER:-swifttrack}"
PG_LOCAL_DB="${PG_LOCAL_DB:-swifttrack}"
PG_LOCAL_LISTEN="${PG_LOCAL_LISTEN:-127.0.0.1}"

die() { echo "pg_local: $*" >&2; exit 1; }

find_bin() {
  if [[ -n "${PG_BIN:-}" ]]; then echo "$PG_BIN"; return; fi
  local d
  d="$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1 || true)"
  if [[ -n "$d" && -x "$d/initdb" ]]; then echo "$d"; return; fi
  if command -v initdb >/dev/null 2>&1; then dirname "$(command -v initdb)"; return; fi
  die "no PostgreSQL server binaries (initdb, pg_ctl): install them, e.g. apt-get install -y postgresql, or set PG_BIN"
}

# Run a command as the cluster owner: `postgres` when we are root, else ourselves.
as_owner() {
  if [[ "$(id -u)" == 0 ]]; then
    id postgres >/dev/null 2>&1 || die "running as root needs the 'postgres' system user"
    runuser -u postgres -- env PATH="$PATH" "$@"
  else
    "$@"
  fi
}

free_port() {
  python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

data="$PG_LOCAL_DIR/data"
sock="$PG_LOCAL_DIR/sock"

start() {
  local bin port password
  bin="$(find_bin)"
  mkdir -p "$PG_LOCAL_DIR" "$sock"
  chmod 700 "$PG_LOCAL_DIR"
  if [[ "$(id -u)" == 0 ]]; then chown -R postgres: "$PG_LOCAL_DIR"; fi
  if [[ -f "$PG_LOCAL_DIR/port" ]]; then
    port="$(cat "$PG_LOCAL_DIR/port")"
  else
    port="${PG_LOCAL_PORT:-$(free_port)}"
    echo "$port" >"$PG_LOCAL_DIR/port"
  fi
  if [[ -f "$PG_LOCAL_DIR/password" ]]; then
    password="$(cat "$PG_LOCAL_DIR/password")"
  else
    password="${PG_LOCAL_PASSWORD:-$(python3 -c 'import secrets; print(secrets.token_hex(16))')}"
    (umask 077 && echo "$password" >"$PG_LOCAL_DIR/password")
  fi
  if [[ ! -f "$data/PG_VERSION" ]]; then
    as_owner "$bin/initdb" -D "$data" -U pgadmin --auth-local=trust --auth-host=scram-sha-256 \
      -E UTF8 --no-instructions >"$PG_LOCAL_DIR/initdb.log" 2>&1 \
      || { cat "$PG_LOCAL_DIR/initdb.log" >&2; die "initdb failed"; }
  fi
  if [[ -n "${PG_LOCAL_ALLOW_CIDR:-}" ]] && ! grep -q "$PG_LOCAL_ALLOW_CIDR" "$data/pg_hba.conf"; then
    echo "host all all $PG_LOCAL_ALLOW_CIDR scram-sha-256" | as_owner tee -a "$data/pg_hba.conf" >/dev/null
  fi
  if ! as_owner "$bin/pg_ctl" -D "$data" status >/dev/null 2>&1; then
    as_owner "$bin/pg_ctl" -D "$data" -l "$PG_LOCAL_DIR/server.log" -w -t 60 start \
      -o "-c listen_addresses=$PG_LOCAL_LISTEN -p $port -k $sock -c fsync=off -c max_connections=200" \
      >/dev/null || { tail -n 20 "$PG_LOCAL_DIR/server.log" >&2; die "pg_ctl start failed"; }
  fi
  local psql=("$bin/psql" -h "$sock" -p "$port" -U pgadmin -d postgres -v ON_ERROR_STOP=1 -qtA)
  # The role and its database; idempotent. The password goes through stdin, not argv.
  as_owner "${psql[@]}" >/dev/null <<SQL
SELECT 'CREATE ROLE "$PG_LOCAL_USER" LOGIN CREATEDB'
WHERE NOT EXISTS (SELECT 1 FROM pg_roles WHERE rolname = '$PG_LOCAL_USER') \gexec
ALTER ROLE "$PG_LOCAL_USER" PASSWORD '$password';
SELECT 'CREATE DATABASE "$PG_LOCAL_DB" OWNER "$PG_LOCAL_USER"'
WHERE NOT EXISTS (SELECT 1 FROM pg_database WHERE datname = '$PG_LOCAL_DB') \gexec
SQL
  (
    umask 077
    cat >"$PG_LOCAL_DIR/env" <<ENV
export PG_LOCAL_DIR='$PG_LOCAL_DIR'
export PG_LOCAL_PORT='$port'
export PG_LOCAL_USER='$PG_LOCAL_USER'
export PG_LOCAL_DB='$PG_LOCAL_DB'
export PGPASSWORD='$password'
export SWIFTTRACK_TEST_PG='postgresql+psycopg://$PG_LOCAL_USER:$password@127.0.0.1:$port/$PG_LOCAL_DB'
ENV
  )
  echo "pg_local: PostgreSQL on $PG_LOCAL_LISTEN:$port, role $PG_LOCAL_USER, database $PG_LOCAL_DB" \
    "(postgresql+psycopg://$PG_LOCAL_USER:***@127.0.0.1:$port/$PG_LOCAL_DB); . $PG_LOCAL_DIR/env"
}

stop() {
  [[ -f "$data/PG_VERSION" ]] || { echo "pg_local: no cluster in $PG_LOCAL_DIR"; return 0; }
  local bin
  bin="$(find_bin)"
  if as_owner "$bin/pg_ctl" -D "$data" status >/dev/null 2>&1; then
    as_owner "$bin/pg_ctl" -D "$data" -w -t 60 -m fast stop >/dev/null
    echo "pg_local: stopped the cluster in $PG_LOCAL_DIR"
  fi
}

case "$cmd" in
  start) start ;;
  stop) stop ;;
  destroy) stop; rm -rf "$PG_LOCAL_DIR"; echo "pg_local: removed $PG_LOCAL_DIR" ;;
  status)
    [[ -f "$data/PG_VERSION" ]] || die "no cluster in $PG_LOCAL_DIR"
    as_owner "$(find_bin)/pg_ctl" -D "$data" status ;;
  *) die "usage: $0 start|stop|status|destroy (got '$cmd')" ;;
esac
