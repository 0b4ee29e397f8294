#!/usr/bin/env bash
# Run a command with a throwaway PostgreSQL cluster on loopback: `scripts/test-postgres.sh CMD [ARGS…]`.
#
# initdb into a temporary directory, pg_ctl start on a free 127.0.0.1 port (no Unix socket outside that
# directory), export CANARY_TEST_POSTGRES_URL (a superuser URL; the tests create and drop one database per
# test), run CMD, then stop the cluster and delete its directory whatever CMD did. initdb refuses to run as
# root, so as root the cluster belongs to the `postgres` system user (the Debian package creates it).
#
# Without PostgreSQL binaries the command still runs, without the variable: the PostgreSQL half of the
# tests then skips and says why. CANARY_TEST_POSTGRES_URL already set → CMD runs against that server.
# The cluster trades durability for speed (fsync off): it holds test data only.
set -euo pipefail

say() { echo "test-postgres: $*" >&2; }

if [ "$#" -eq 0 ]; then
    say "usage: scripts/test-postgres.sh CMD [ARGS…]"
    exit 2
fi

if [ -n "${CANARY_TEST_POSTGRES_URL:-}" ]; then
    exec "$@"
fi

pg_bin=""
if command -v pg_config >/dev/null 2>&1 && [ -x "$(pg_config --bindir)/initdb" ]; then
    pg_bin="$(pg_config --bindir)"
fi
if [ -z "$pg_bin" ]; then
    # Debian keeps the server binaries out of PATH, one directory per major version; take the newest.
    for dir in $(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V -r); do
        if [ -x "$dir/initdb" ] && [ -x "$dir/pg_ctl" ]; then
            pg_bin="$dir"
            break
        fi
    done
fi
if [ -z "$pg_bin" ] && command -v initdb >/dev/null 2>&1 && command -v pg_ctl >/dev/null 2>&1; then
    pg_bin="$(dirname "$(command -v initdb)")"
fi
if [ -z "$pg_bin" ]; then
    say "no PostgreSQL server binaries found (Debian: apt-get install postgresql); PostgreSQL tests will skip"
    exec "$@"
fi

as_owner=()
if [ "$(id -u)" -eq 0 ]; then
    if ! id postgres >/dev/null 2>&1; then
        say "running as root and there is no 'postgres' user to own the cluster; PostgreSQL tests will skip"
        exec "$@"
    fi
    as_owner=(runuser -u postgres --)
fi

tmp="$(mktemp -d "${TMPDIR:-/tmp}/canary-pg.XXXXXX")"
chmod 755 "$tmp"
[ "${#as_owner[@]}" -gt 0 ] && chown postgres "$tmp"
data="$tmp/data"
port="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"

cleanup() {
    "${as_owner[@]}" "$pg_bin/pg_ctl" -D "$data" -m immediate -w stop >/dev/null 2>&1 || true
    rm -rf "$tmp"
}
trap cleanup EXIT

"${as_owner[@]}" "$pg_bin/initdb" -D "$data" -U canary --auth=trust --encoding=UTF8 --no-sync >"$tmp/initdb.log" 2>&1 ||
    { say "initdb failed:"; cat "$tmp/initdb.log" >&2; exit 1; }
options="-c listen_addresses=127.0.0.1 -c port=$port -c unix_socket_directories=$tmp -c max_connections=300"
options="$options -c fsync=off -c synchronous_commit=off -c full_page_writes=off"
"${as_owner[@]}" "$pg_bin/pg_ctl" -D "$data" -o "$options" -l "$tmp/server.log" -w -t 60 start >/dev/null ||
    { say "the server did not start:"; cat "$tmp/server.log" >&2; exit 1; }

export CANARY_TEST_POSTGRES_URL="postgresql+psycopg://canary@127.0.0.1:$port/postgres"
say "PostgreSQL $("$pg_bin/postgres" --version | awk '{print $3}') on 127.0.0.1:$port"
set +e
"$@"
status=$?
set -e
exit "$status"
