#!/usr/bin/env bash
# Soak test (issue 9 item 14): one posecast-server with 200 demo avatars on
# 127.0.0.1 (port chosen by the server) for --minutes, under
#   50 reading clients       posecast-loadtest --fleet-style run against --host/--port (gap-checked)
#    5 connect/leave per s   tools/attack.py churn
#    2 never-reading clients tools/attack.py stall (MAT43_F32 "*", 4 KiB receive buffer; reconnected when cut)
#    1 garbage client per s  tools/attack.py garbage
# Every 10 s: server RSS (VmRSS) and open fds, plus the `stats` reply (late
# and skipped ticks, clients, dropped frames, client bytes) and the load
# average -> out/soak/samples.csv. At the end: every client stopped, a final
# `posecast-client verify --frames 300 --against out/demo.glb`, then the fd
# count must return to its baseline.
# Targets (exit 1 when one is missed): RSS growth after the warm-up <= 5 %;
# fds back to baseline; late ticks <= --max-late (0); verify passes; the
# churn, stall and reader clients saw no failure; the server stays alive.
# RSS growth compares sustained levels: the median RSS of the first third of
# the samples after the warm-up with the median of the last third (a leak
# moves both medians apart; a transient spike does not); the peak is reported.
# Usage: tools/soak.sh [--minutes M] [--avatars N] [--readers R] [--build DIR] [--out DIR] [--max-late N]
#        tools/soak.sh --recheck DIR      evaluate the targets again on a finished run's files
set -u -o pipefail

minutes=10 avatars=200 readers=50 build=build out=out/soak max_late=0 recheck=
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes=$2; shift 2 ;;
    --avatars) avatars=$2; shift 2 ;;
    --readers) readers=$2; shift 2 ;;
    --build) build=$2; shift 2 ;;
    --out) out=$2; shift 2 ;;
    --max-late) max_late=$2; shift 2 ;;
    --recheck) recheck=$2; shift 2 ;;
    -h|--help) sed -n 2,24p "$0"; exit 0 ;;
    *) echo "soak.sh: unknown option $1" >&2; exit 2 ;;
  esac
done
cd "$(dirname "$0")/.."
summarize() {  # $1 = run directory holding samples.csv and result.env
  # shellcheck disable=SC1091
  . "$1/result.env"
  python3 - "$1/samples.csv" "$warmup_s" "$fd_base" "${fd_end:-NA}" "$max_late" "$alive" "$verify_rc" \
    "$readers_rc" "$churn_rc" "$stall_rc" "$garbage_rc" "$1" <<'EOF' | tee "$1/summary.txt"
import csv, json, sys
path, warmup, fd_base, fd_end, max_late, alive, verify_rc = sys.argv[1:8]
rc = dict(zip(["readers", "churn", "stall", "garbage"], map(int, sys.argv[8:12])))
out = sys.argv[12]
rows = [r for r in csv.DictReader(open(path))]
timed = [r for r in rows if r["t_s"] != "end" and r["rss_kb"]]
warm = [r for r in timed if int(r["t_s"]) >= int(warmup)]
ok = True
def check(name, good, detail):
    global ok
    ok &= bool(good)
    print(f"{'PASS' if good else 'FAIL'}  {name}: {detail}")
if len(warm) >= 3:
    import statistics
    rss = [int(r["rss_kb"]) for r in warm]
    k = max(1, len(rss) // 3)
    ref = statistics.median(rss[:k]); end = statistics.median(rss[-k:])
    growth = (end - ref) / ref * 100
    peak_i = max(range(len(rss)), key=lambda i: rss[i])
    check("RSS growth after warm-up <= 5 %", growth <= 5.0,
          f"median {ref:.0f} kB over {warm[0]['t_s']}..{warm[k - 1]['t_s']} s -> median {end:.0f} kB over "
          f"{warm[-k]['t_s']}..{warm[-1]['t_s']} s: {growth:+.2f} %")
    print(f"INFO  RSS after warm-up: min {min(rss)} kB, peak {rss[peak_i]} kB at {warm[peak_i]['t_s']} s "
          f"({(rss[peak_i] - ref) / ref * 100:+.1f} % over the first median), "
          f"{sum(r > ref * 1.05 for r in rss)} of {len(rss)} samples more than 5 % above it, last {rss[-1]} kB")
else:
    check("RSS samples", False, "none after the warm-up")
fds = [int(r["fds"]) for r in timed if r["fds"]]
check("fds back to baseline", fd_end != "NA" and int(fd_end) <= int(fd_base),
      f"baseline {fd_base}, after the churn {fd_end} (during: min {min(fds, default=0)}, max {max(fds, default=0)})")
last = rows[-1] if rows else {}
late = last.get("late_ticks") or "NA"; skipped = last.get("skipped_ticks") or "NA"
loads = [float(r["loadavg1"]) for r in timed if r["loadavg1"]]
check(f"late ticks <= {max_late}", late != "NA" and int(late) <= int(max_late),
      f"late {late}, skipped {skipped}, load average (1 min) during the run {min(loads, default=0):.2f}..{max(loads, default=0):.2f}")
check("verify --frames 300 --against out/demo.glb", verify_rc == "0", f"exit {verify_rc} ({out}/verify.txt)")
check("server alive to the end", alive == "1", "")
try:
    f = json.load(open(f"{out}/readers.json")).get("fleet", {})
    print(f"INFO  readers: {f.get('clients')} clients, frames {f.get('frames')} of {f.get('expected')} expected, "
          f"gaps {f.get('gaps')}, min client ratio {f.get('min_client_ratio')}, arrival jitter p99 {f.get('arrival_jitter_us_p99')} us")
except Exception as e:
    print("INFO  readers: no fleet result", e)
for k, v in rc.items():
    try:
        detail = open(f"{out}/{k}.json").read().strip()[:600]
    except OSError:
        detail = ""
    check(f"{k} clients", v == 0, f"exit {v} {detail}")
print("SOAK", "PASSED" if ok else "FAILED")
sys.exit(0 if ok else 1)
EOF
}

if [ -n "$recheck" ]; then summarize "$recheck"; exit; fi
server_bin=$build/server/posecast-server client_bin=$build/client/posecast-client
loadtest_bin=$build/bench/posecast-loadtest
for b in "$server_bin" "$client_bin" "$loadtest_bin"; do
  [ -x "$b" ] || { echo "soak.sh: $b not built" >&2; exit 2; }
done
total_s=$(python3 -c "print(int(round(float('$minutes') * 60)))")
# Warm-up: the first minute of a 10-minute run; a quarter of a shorter one.
warmup_s=$(( total_s >= 240 ? 60 : total_s / 4 ))
mkdir -p "$out" out
rm -f "$out"/*.csv "$out"/*.log "$out"/*.json "$out"/*.txt
[ -f out/demo.glb ] || "$client_bin" make-avatar out/demo.glb >/dev/null || exit 2

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
  [ -n "${server_pid:-}" ] && kill "$server_pid" 2>/dev/null
  wait 2>/dev/null
}
trap cleanup EXIT
trap 'exit 130' INT TERM

{
  echo "date_utc: $(date -u +%FT%TZ)"
  echo "host: $(hostname) nproc: $(nproc) cpu: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ //')"
  echo "loadavg_before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "commit: $(git rev-parse --short HEAD 2>/dev/null)"
  echo "command: tools/soak.sh --minutes $minutes --avatars $avatars --readers $readers"
} > "$out/run.txt"
cat "$out/run.txt"

"$server_bin" --demo "$avatars" --port 0 --http-port off --stats 10 > "$out/server.stdout" 2> "$out/server.log" &
server_pid=$!
port=
for _ in $(seq 100); do
  port=$(head -1 "$out/server.stdout" 2>/dev/null | sed -n 's/^listening on 127\.0\.0\.1:\([0-9]*\)$/\1/p')
  [ -n "$port" ] && break
  sleep 0.1
done
[ -n "$port" ] || { echo "soak.sh: server did not print its listening line" >&2; exit 2; }
sleep 1
fd_count() { ls "/proc/$server_pid/fd" 2>/dev/null | wc -l; }
rss_kb() { awk '/^VmRSS:/ {print $2}' "/proc/$server_pid/status" 2>/dev/null; }
fd_base=$(fd_count)
echo "server pid $server_pid port $port, baseline fds $fd_base, RSS $(rss_kb) kB" | tee -a "$out/run.txt"

client_s=$(( total_s - 5 ))
"$loadtest_bin" --host 127.0.0.1 --port "$port" --avatars "$avatars" --clients "$readers" --per-client 4 \
  --warmup 2 --seconds "$(( client_s - 5 ))" --json > "$out/readers.json" 2> "$out/readers.log" &
pids+=($!); readers_pid=$!
python3 tools/attack.py churn --port "$port" --seconds "$client_s" --rate 5 > "$out/churn.json" 2> "$out/churn.log" &
pids+=($!); churn_pid=$!
python3 tools/attack.py stall --port "$port" --seconds "$client_s" --count 2 > "$out/stall.json" 2> "$out/stall.log" &
pids+=($!); stall_pid=$!
python3 tools/attack.py garbage --port "$port" --seconds "$client_s" --interval 1 > "$out/garbage.json" 2> "$out/garbage.log" &
pids+=($!); garbage_pid=$!

csv=$out/samples.csv
echo "t_s,rss_kb,fds,clients,late_ticks,skipped_ticks,dropped_frames,client_bytes,tick_us_p99,loadavg1" > "$csv"
sample() {
  local t=$1 st
  st=$(timeout 5 python3 tools/attack.py stats --port "$port" 2>/dev/null)
  local fields
  fields=$(printf '%s' "$st" | python3 -c 'import json,sys
try: j=json.load(sys.stdin)
except Exception: j={}
print(",".join(str(j.get(k,"")) for k in ("clients","late_ticks","skipped_ticks","dropped_frames","client_bytes","tick_us_p99")))')
  echo "$t,$(rss_kb),$(fd_count),$fields,$(cut -d' ' -f1 /proc/loadavg)" >> "$csv"
}
start=$(date +%s)
for ((t = 0; t <= total_s; t += 10)); do
  now=$(( $(date +%s) - start ))
  [ "$now" -lt "$t" ] && sleep $(( t - now ))
  kill -0 "$server_pid" 2>/dev/null || { echo "soak.sh: server died at ${t}s" >&2; break; }
  sample "$t"
  tail -1 "$csv"
done

# Stop: the clients end by themselves at client_s; wait for them (bounded).
status=0
for p in "$readers_pid" "$churn_pid" "$stall_pid" "$garbage_pid"; do
  for _ in $(seq 60); do kill -0 "$p" 2>/dev/null || break; sleep 1; done
  kill "$p" 2>/dev/null
done
wait "$readers_pid"; readers_rc=$?
wait "$churn_pid"; churn_rc=$?
wait "$stall_pid"; stall_rc=$?
wait "$garbage_pid"; garbage_rc=$?
pids=()

alive=1; kill -0 "$server_pid" 2>/dev/null || alive=0
verify_rc=2
if [ "$alive" = 1 ]; then
  timeout 120 "$client_bin" verify --port "$port" --frames 300 --against out/demo.glb > "$out/verify.txt" 2>&1
  verify_rc=$?
  # The verify run also returns its fd; give the server a moment to close what was cut.
  fd_end=
  for _ in $(seq 20); do fd_end=$(fd_count); [ "$fd_end" -le "$fd_base" ] && break; sleep 0.5; done
  sample end
fi

cat > "$out/result.env" <<ENV
warmup_s=$warmup_s fd_base=$fd_base fd_end=${fd_end:-NA} max_late=$max_late alive=$alive verify_rc=$verify_rc
readers_rc=$readers_rc churn_rc=$churn_rc stall_rc=$stall_rc garbage_rc=$garbage_rc
ENV
summarize "$out"
status=$?
# Disconnect reasons, counted, for the record.
# (text log: `TS info disconnect client=... peer=... reason="..."`, the reason last)
sed -n 's/^[^ ]* info disconnect .* reason=//p' "$out/server.log" | sed 's/^"\(.*\)"$/\1/; s/[0-9][0-9]*/N/g' | sort | uniq -c |
  sort -rn > "$out/disconnects.txt"
kill -TERM "$server_pid" 2>/dev/null; wait "$server_pid" 2>/dev/null; server_pid=
exit $status
