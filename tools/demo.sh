#!/usr/bin/env bash
# The README's main job, run by `./dev demo` after the Release build: start
# the server with the built-in demo avatars and its browser viewer, watch one
# avatar live in ASCII for DEMO_SECONDS (10) while the viewer's URL is open to
# a browser, then verify the stream against the same avatar sampled locally.
# DEMO_HTTP_PORT (7480) is the viewer's port; 0 takes a free one.
# Exits with verify's code (0 = every check passed).
set -euo pipefail
build=${1:-build}
seconds=${DEMO_SECONDS:-10}
http_port=${DEMO_HTTP_PORT:-7480}
server="$build/server/posecast-server"
client="$build/client/posecast-client"
mkdir -p out
"$client" make-avatar out/demo.glb

log=$(mktemp)
"$server" --port 0 --http-port "$http_port" --demo 8 --stats 5 >"$log" 2>&1 &
server_pid=$!
trap 'kill -TERM $server_pid 2>/dev/null || true; wait $server_pid 2>/dev/null || true; rm -f "$log"' EXIT
for _ in $(seq 100); do grep -q '^http on' "$log" && break; kill -0 $server_pid 2>/dev/null || break; sleep 0.05; done
port=$(sed -n 's/^listening on .*:\([0-9]*\)$/\1/p' "$log" | head -1)
http=$(sed -n 's/^http on \(.*\)$/\1/p' "$log" | head -1)
[ -n "$port" ] && [ -n "$http" ] || { cat "$log" >&2; echo "demo: the server did not start" >&2; exit 2; }
viewer="http://$http/"
echo "demo: server listening on 127.0.0.1:$port (8 demo avatars at 30 Hz); live view for ${seconds}s" >&2
echo "demo: open $viewer in a browser" >&2

"$client" render --ascii --port "$port" --avatar demo-0 --file out/demo.glb --seconds "$seconds" --size 72x34
echo "demo: verifying 90 frames of every avatar against out/demo.glb" >&2
rc=0
"$client" verify --port "$port" --frames 90 --against out/demo.glb || rc=$?
echo "--- server log ---"
cat "$log"
echo "demo: the viewer was at $viewer (DEMO_SECONDS=300 ./dev demo keeps it up longer)" >&2
exit $rc
