#!/usr/bin/env bash
# Install (if needed) and start a local PostgreSQL server with a racer5 test database.
# Prints the SQLAlchemy URL for Optuna on stdout. Debian packages; needs root (as CI has).
set -euo pipefail
# the server binary, not just the client tools, decides whether to install
if ! ls /usr/lib/postgresql/*/bin/postgres >/dev/null 2>&1 || ! command -v pg_ctlcluster >/dev/null 2>&1; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq >&2
  apt-get install -y -qq postgresql >&2
fi
version=$(ls -d /usr/lib/postgresql/*/bin/postgres | sed 's|/usr/lib/postgresql/\([^/]*\)/.*|\1|' | sort -V | tail -n 1)
if ! pg_lsclusters -h | awk '{print $1" "$2}' | grep -q "^$version main$"; then
  pg_createcluster "$version" main >&2
fi
pg_ctlcluster "$version" main start >&2 || true   # already running is fine
for _ in $(seq 1 30); do
  pg_isready -q -h localhost && break
  sleep 1
done
# from / : the postgres user cannot enter a private working directory (psql says so, on stderr)
run() { (cd / && su postgres -c "psql -v ON_ERROR_STOP=1 -qAt -c \"$1\""); }
[ "$(run "SELECT 1 FROM pg_roles WHERE rolname='racer5'")" = "1" ] || run "CREATE ROLE racer5 LOGIN PASSWORD 'racer5'" >&2
run "DROP DATABASE IF EXISTS racer5_test" >&2
run "CREATE DATABASE racer5_test OWNER racer5" >&2
echo "postgresql+psycopg2://racer5:racer5@localhost:5432/racer5_test"
