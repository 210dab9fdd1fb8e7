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
"$prefix/bin/posecast-server" --config "$share/scenes/example.json" --port 0 --http-port 0 --log-format json \
  >"$work/server.out" 2>"$work/server.log" &
server_pid=$!
port=
http_port=
for _ in $(seq 100); do
  port=$(sed -n 's/^listening on 127\.0\.0\.1:\([0-9]*\)$/\1/p' "$work/server.out" | head -1)
  http_port=$(sed -n 's/^http on 127\.0\.0\.1:\([0-9]*\)$/\1/p' "$work/server.out" | head -1)
  [ -n "$port" ] && [ -n "$http_port" ] && break
  sleep 0.05
done
[ -n "$port" ] && [ -n "$http_port" ] || { cat "$work/server.log" >&2; fail "the installed server did not listen"; }

"$prefix/bin/posecast-client" make-avatar "$work/demo.glb"
"$prefix/bin/posecast-client" verify --port "$port" --avatar walker --frames 30 --against "$work/demo.glb" \
  >"$work/verify.out" || { cat "$work/verify.out" >&2; fail "verify against the installed server"; }

# It found its shared files under its own prefix, and serves the viewer from there.
serving=$(grep '"event":"serving"' "$work/server.log") || { cat "$work/server.log" >&2; fail "no serving line"; }
[[ "$serving" == *"\"shared_dir\":\"$share\""* ]] || fail "shared files not found at $share: $serving"
[[ "$serving" == *"\"web_root\":\"$share/web\""* ]] || fail "web root is not $share/web: $serving"
if [ -f "$share/web/index.html" ]; then
  exec 3<>"/dev/tcp/127.0.0.1/$http_port"
  printf 'GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n' >&3
  status=$(head -1 <&3 | tr -d '\r')
  exec 3<&-
  [ "$status" = "HTTP/1.1 200 OK" ] || fail "GET / of the installed viewer: $status"
  echo "install_test: the installed server serves the installed viewer ($share/web/index.html)"
else
  echo "install_test: SKIP web root fetch: share/posecast/web has no index.html yet (the viewer is not in this tree)"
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
