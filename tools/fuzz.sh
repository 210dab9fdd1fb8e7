#!/usr/bin/env bash
# Runs each libFuzzer target for SECONDS (default 5) from a seed corpus the
# encoders write. Usage: tools/fuzz.sh BUILD_DIR [SECONDS]. New inputs found
# go to out/fuzz/<target>/ (not committed); crashes stop the run with exit 1.
set -euo pipefail
build=${1:?usage: tools/fuzz.sh BUILD_DIR [SECONDS]}
seconds=${2:-5}
corpus=out/fuzz
rm -rf "$corpus/seed"
"$build/fuzz/fuzz_make_corpus" "$corpus/seed/frame" "$corpus/seed/control"
for target in frame_decoder_fuzz control_parser_fuzz; do
  kind=${target%%_*}
  mkdir -p "$corpus/$target"
  echo "fuzz: $target for ${seconds}s" >&2
  rc=0
  "$build/fuzz/$target" -max_total_time="$seconds" -dict=fuzz/messages.dict -print_final_stats=1 \
    -artifact_prefix="$corpus/$target-" "$corpus/$target" "$corpus/seed/$kind" >"$corpus/$target.log" 2>&1 || rc=$?
  grep -E "^stat::number_of_executed_units|SUMMARY|ERROR" "$corpus/$target.log" >&2 || true
  if [ "$rc" -ne 0 ]; then tail -40 "$corpus/$target.log" >&2; echo "fuzz: $target failed (exit $rc)" >&2; exit 1; fi
done
