#!/usr/bin/env bash
# Shutdown stress (issue 9 defect 2): N cycles of
#   start posecast-server --port 0 -> wait for its `listening on` line (5 s max)
#   -> SIGTERM -> it must exit with status 0 within 2 s.
# A hang is reported with its cycle number and the threads' kernel wait
# channels, the server is killed (SIGKILL) and the run goes on; exit 1 when
# any cycle hung, exited non-zero or did not start, else 0.
# Usage: tools/stop_stress.sh [N=500] [--server-bin BIN] [--demo K] [--stop-on-hang]
set -u -o pipefail
cd "$(dirname "$0")/.."
n=500 server_bin=build/server/posecast-server demo=4 stop_on_hang=0
while [ $# -gt 0 ]; do
  case "$1" in
    --server-bin) server_bin=$2; shift 2 ;;
    --demo) demo=$2; shift 2 ;;
    --stop-on-hang) stop_on_hang=1; shift ;;
    -h|--help) sed -n 2,9p "$0"; exit 0 ;;
    *) n=$1; shift ;;
  esac
done
[ -x "$server_bin" ] || { echo "stop_stress.sh: $server_bin not built" >&2; exit 2; }
tmp=$(mktemp -d)
pid=
trap '[ -n "$pid" ] && kill -9 "$pid" 2>/dev/null; rm -rf "$tmp"' EXIT

hangs=0 bad_exit=0 no_start=0 worst_ms=0 total_ms=0
t_start=$(date +%s)
for ((i = 1; i <= n; i++)); do
  "$server_bin" --demo "$demo" --port 0 --http-port off --quiet > "$tmp/out" 2> "$tmp/err" &
  pid=$!
  started=0
  for _ in $(seq 500); do
    if grep -q '^listening on 127\.0\.0\.1:[0-9]*$' "$tmp/out" 2>/dev/null; then started=1; break; fi
    kill -0 "$pid" 2>/dev/null || break
    sleep 0.01
  done
  if [ "$started" = 0 ]; then
    echo "cycle $i: no listening line within 5 s: $(head -c 300 "$tmp/err")"
    no_start=$((no_start + 1)); kill -9 "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; pid=
    continue
  fi
  t0=$(date +%s%N)
  kill -TERM "$pid"
  exited=0
  # Poll by the clock, not by a count: on a loaded machine 200 polls of
  # 10 ms took 3.3 s, which would have stretched the 2 s limit.
  while (( $(date +%s%N) - t0 < 2000000000 )); do
    kill -0 "$pid" 2>/dev/null || { exited=1; break; }
    sleep 0.01
  done
  # kill -0 also succeeds on a zombie: the wait below reaps it at once.
  if [ "$exited" = 0 ] && grep -q '^State:.*Z' "/proc/$pid/status" 2>/dev/null; then exited=1; fi
  ms=$(( ($(date +%s%N) - t0) / 1000000 ))
  if [ "$exited" = 0 ]; then
    hangs=$((hangs + 1))
    echo "cycle $i: HANG, still running ${ms} ms after SIGTERM (pid $pid); thread wait channels:"
    for t in /proc/"$pid"/task/*; do
      echo "  $(basename "$t") $(cat "$t/comm" 2>/dev/null) $(cat "$t/wchan" 2>/dev/null) $(awk '/^State/ {print $2}' "$t/status" 2>/dev/null)"
    done
    kill -9 "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; pid=
    [ "$stop_on_hang" = 1 ] && break
    continue
  fi
  wait "$pid"; rc=$?; pid=
  if [ "$rc" != 0 ]; then
    bad_exit=$((bad_exit + 1))
    echo "cycle $i: exit status $rc after SIGTERM: $(head -c 300 "$tmp/err")"
  fi
  total_ms=$((total_ms + ms)); [ "$ms" -gt "$worst_ms" ] && worst_ms=$ms
  [ $((i % 100)) = 0 ] && echo "... $i cycles, $hangs hangs" >&2
done
done_cycles=$(( i > n ? n : i ))
echo "stop_stress: $done_cycles cycles of $server_bin in $(( $(date +%s) - t_start )) s: $hangs hung (> 2 s), $bad_exit exited non-zero, $no_start did not start; SIGTERM to exit mean $(( total_ms / (done_cycles > 0 ? done_cycles : 1) )) ms, worst $worst_ms ms (of those that exited)"
[ $((hangs + bad_exit + no_start)) = 0 ]
