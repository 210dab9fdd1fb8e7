#!/usr/bin/env bash
# The README's main job, run by `./dev demo` after the Release build.
set -euo pipefail
build=${1:-build}
client="$build/client/posecast-client"
mkdir -p out
"$client" make-avatar out/demo.glb
"$client" info out/demo.glb
echo "--- sample: walk at t = 0.25 s, palette space (first joint) ---"
"$client" sample out/demo.glb --clip walk --times 0.25 | head -c 400; echo " ..."
