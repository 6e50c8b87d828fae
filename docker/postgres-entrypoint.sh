#!/usr/bin/env bash
# The PostgreSQL container of docker/docker-compose.cluster.yml (docker/Dockerfile.cluster,
# target postgres): makes the cluster at first start in the volume (user chs with the
# password CHS_DB_PASSWORD, scram-sha-256 over the network, database chs), then runs the
# server in the foreground. fsync and synchronous_commit stay on: a commit chs acknowledges
# is on disk.
set -euo pipefail
BIN=$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -1)
: "${CHS_DB_PASSWORD:?set CHS_DB_PASSWORD}"
if [ ! -s "$PGDATA/PG_VERSION" ]; then
  pw=$(mktemp)
  printf '%s\n' "$CHS_DB_PASSWORD" >"$pw"
  "$BIN/initdb" -D "$PGDATA" -U chs --pwfile="$pw" -A scram-sha-256 -E UTF8 >/dev/null
  rm -f "$pw"
  echo "host all all 0.0.0.0/0 scram-sha-256" >>"$PGDATA/pg_hba.conf"
  echo "host all all ::/0 scram-sha-256" >>"$PGDATA/pg_hba.conf"
  echo "CREATE DATABASE chs" | "$BIN/postgres" --single -D "$PGDATA" postgres >/dev/null
  echo "chs-postgres: cluster made in $PGDATA"
fi
exec "$BIN/postgres" -D "$PGDATA" -c listen_addresses='*' -c max_connections=200
