#!/usr/bin/env bash
# Issue 16: install the build into a temporary prefix and use only what was
# installed, from a directory outside the source and build trees: every
# binary's --version against the CMake version and git's HEAD, the shared files
# and man pages in place, the installed server on the installed example scene
# verified by the installed client, the server finding its shared files under
# its own prefix, and the installed load test finding the server beside it.
#   install_test.sh BUILD_DIR SOURCE_DIR PROJECT_VERSION MAN_PAGES(ON|OFF)
set -euo pipefail
build=$(cd "$1" && pwd)
source_dir=$(cd "$2" && pwd)
version=$3
man_pages=$4

work=$(mktemp -d)
server_pid=
cleanup() {
  [ -z "$server_pid" ] || kill -KILL "$server_pid" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
fail() { echo "install_test: FAIL: $*" >&2; exit 1; }

cmake --install "$build" --prefix "$work/prefix" >/dev/null
prefix=$(realpath "$work/prefix")  # the server resolves its own path through symlinks
share=$prefix/share/posecast
cd "$work"

# Versions: the independent reference is CMake's project version and git itself.
commit=unknown
if git -C "$source_dir" rev-parse --git-dir >/dev/null 2>&1; then commit=$(git -C "$source_dir" rev-parse --short=7 HEAD); fi
for program in posecast-server posecast-client posecast-loadtest; do
  [ -x "$prefix/bin/$program" ] || fail "$program not installed in $prefix/bin"
  got=$("$prefix/bin/$program" --version)
  [ "$got" = "$program $version ($commit)" ] ||
    fail "$program --version: '$got', expected '$program $version ($commit)' (built from another commit? rebuild)"
  if [ "$man_pages" = ON ]; then
    gzip -t "$prefix/share/man/man1/$program.1.gz" || fail "no man page $program.1.gz"
  fi
done

for f in scenes/example.json scenes/demo.json web/posecast.js; do
  [ -f "$share/$f" ] || fail "share/posecast/$f not installed"
done
for d in web/test web/bench web/browser-test; do
  [ ! -e "$share/$d" ] || fail "share/posecast/$d must not be installed"
done

# The installed server on the installed example scene.
"$prefix/bin/posecast-server" --config "$share/scenes/example.json" --port 0 --log-format json \
  >"$work/server.out" 2>"$work/server.log" &
server_pid=$!
port=
for _ in $(seq 100); do
  port=$(sed -n 's/^listening on 127\.0\.0\.1:\([0-9]*\)$/\1/p' "$work/server.out" | head -1)
  [ -n "$port" ] && break
  sleep 0.05
done
[ -n "$port" ] || { cat "$work/server.log" >&2; fail "the installed server did not listen"; }

"$prefix/bin/posecast-client" make-avatar "$work/demo.glb"
"$prefix/bin/posecast-client" verify --port "$port" --avatar walker --frames 30 --against "$work/demo.glb" \
  >"$work/verify.out" || { cat "$work/verify.out" >&2; fail "verify against the installed server"; }

grep -q "\"event\":\"serving\".*\"shared_dir\":\"$share\"" "$work/server.log" ||
  { cat "$work/server.log" >&2; fail "the installed server did not find its shared files at $share"; }
shared_dir=$share
if [ -f "$shared_dir/web/index.html" ]; then
  echo "install_test: the installed server's shared directory holds the viewer ($shared_dir/web/index.html)"
else
  echo "install_test: SKIP web root check: share/posecast/web has no index.html yet (the viewer is not in this tree)"
fi

kill -TERM "$server_pid"
rc=0
wait "$server_pid" || rc=$?
server_pid=
[ "$rc" -eq 0 ] || fail "the installed server exited $rc on SIGTERM"

"$prefix/bin/posecast-loadtest" --avatars 2 --clients 1 --per-client 1 --seconds 0.5 --warmup 0.2 \
  --max-late 1000 --max-dropped 1000 >"$work/loadtest.out" 2>&1 ||
  { cat "$work/loadtest.out" >&2; fail "the installed load test (does it find the server beside it?)"; }

echo "install_test: PASS ($prefix)"
