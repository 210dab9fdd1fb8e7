#!/usr/bin/env python3
"""Hostile and churning posecast clients, written from proto/PROTOCOL.md only.

Standard library only (socket, struct, json). Every mode talks to 127.0.0.1,
is bounded in count and time and stops by itself; each prints one JSON
summary line on stdout (progress on stderr).

  attack.py stats    --port P                 one `stats` reply (JSON)
  attack.py churn    --port P --seconds S     --rate clients/s that connect, subscribe, read a few frames, close
  attack.py stall    --port P --seconds S     --count never-reading MAT43_F32 "*" subscribers, reconnected when cut
  attack.py garbage  --port P --seconds S     one hostile connection per --interval (random bytes, bad headers, ...)
  attack.py reader   --port P --seconds S     one reader that checks sequence continuity
  attack.py pipeline --server-bin BIN ...     the issue-9 attack: pipelined subscribes that are never read,
                                              against a server this mode starts (and kills past --rss-cap-mb)
"""
import argparse
import errno
import json
import os
import random
import selectors
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time

HOST = "127.0.0.1"  # loopback only, by design
MAGIC = 0x54534350
T_HELLO, T_WELCOME, T_CONTROL, T_SKELETON, T_POSE = 1, 2, 3, 4, 5
MAX_BODY = 1 << 20



def disconnect_reason(line):
    """The reason of a server log line about a disconnect, else None. The text
    log writes `TS info disconnect client=... peer=... reason=VALUE`, VALUE
    bare or a JSON string; servers before issue 16 wrote `client P disconnected: REASON`."""
    if " disconnect " in line and " reason=" in line:
        rest = line.split(" reason=", 1)[1].strip()
        return json.JSONDecoder().raw_decode(rest)[0] if rest.startswith('"') else rest.split(" ", 1)[0]
    if "disconnected:" in line:
        return line.split("disconnected:", 1)[1].strip()
    return None

def log(*a):
    print("attack.py:", *a, file=sys.stderr, flush=True)


def header(body_len, typ, reserved=0):
    return struct.pack("<IHH", body_len, typ, reserved)


def msg(typ, body):
    return header(len(body), typ) + body


def hello(name=b"attack.py", vmin=1, vmax=1):
    return msg(T_HELLO, struct.pack("<IHHB", MAGIC, vmin, vmax, len(name)) + name)


def control(obj):
    return msg(T_CONTROL, json.dumps(obj, separators=(",", ":")).encode())


class Conn:
    """A blocking client socket with a deadline-bounded message reader."""

    def __init__(self, port, rcvbuf=None, timeout=5.0):
        self.s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf:
            self.s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.s.settimeout(timeout)
        self.s.connect((HOST, port))
        self.buf = bytearray()

    def send(self, data):
        self.s.sendall(data)

    def _fill(self, n, deadline):
        while len(self.buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("read timed out")
            self.s.settimeout(left)
            chunk = self.s.recv(1 << 16)
            if not chunk:
                raise EOFError("server closed")
            self.buf += chunk

    def read_msg(self, timeout=5.0):
        deadline = time.monotonic() + timeout
        self._fill(8, deadline)
        length, typ, res = struct.unpack_from("<IHH", self.buf, 0)
        if length > MAX_BODY or res != 0 or typ not in (1, 2, 3, 4, 5):
            raise ValueError(f"bad header from server: len={length} type={typ} reserved={res}")
        self._fill(8 + length, deadline)
        body = bytes(self.buf[8:8 + length])
        del self.buf[:8 + length]
        return typ, body

    def read_control(self, timeout=5.0):
        """Next CONTROL reply, skipping SKELETON/POSE."""
        deadline = time.monotonic() + timeout
        while True:
            typ, body = self.read_msg(max(0.01, deadline - time.monotonic()))
            if typ == T_CONTROL:
                return json.loads(body)

    def handshake(self, timeout=5.0):
        self.send(hello())
        typ, body = self.read_msg(timeout)
        if typ == T_CONTROL:
            raise RuntimeError(f"refused: {body[:200]!r}")
        if typ != T_WELCOME:
            raise RuntimeError(f"expected WELCOME, got type {typ}")
        _magic, _ver, hz = struct.unpack_from("<IHH", body, 0)
        return hz

    def close(self):
        try:
            self.s.close()
        except OSError:
            pass


def stats_once(port, timeout=3.0):
    c = Conn(port, timeout=timeout)
    try:
        c.handshake(timeout)
        c.send(control({"type": "stats", "id": 1}))
        return c.read_control(timeout)
    finally:
        c.close()


def avatar_count(port):
    c = Conn(port)
    try:
        c.handshake()
        c.send(control({"type": "list", "id": 1}))
        return len(c.read_control(10.0).get("avatars", []))
    finally:
        c.close()


# ---------------------------------------------------------------- stats ---

def mode_stats(a):
    print(json.dumps(stats_once(a.port)), flush=True)
    return 0


# ---------------------------------------------------------------- churn ---

def mode_churn(a):
    """--rate clients per second: handshake, subscribe one avatar, read a few POSE frames, close."""
    n_avatars = max(1, avatar_count(a.port))
    rng = random.Random(a.seed)
    ok = fail = 0
    errors = {}
    end = time.monotonic() + a.seconds
    next_round = time.monotonic()
    rounds = 0
    while time.monotonic() < end and rounds < a.seconds * 2 + 10:
        rounds += 1
        for _ in range(a.rate):
            c = None
            try:
                c = Conn(a.port, timeout=3.0)
                c.handshake(3.0)
                enc = rng.choice(["TRS_Q", "TRS_F32", "MAT43_F32"])
                c.send(control({"type": "subscribe", "id": 1, "avatars": rng.randrange(n_avatars), "encoding": enc}))
                r = c.read_control(3.0)
                if r.get("type") != "subscribed":
                    raise RuntimeError(f"subscribe: {r}")
                poses = 0
                while poses < a.frames:
                    typ, _ = c.read_msg(3.0)
                    poses += typ == T_POSE
                ok += 1
            except Exception as e:  # noqa: BLE001 - counted, reported
                fail += 1
                k = type(e).__name__ + ": " + str(e)[:80]
                errors[k] = errors.get(k, 0) + 1
            finally:
                if c:
                    c.close()
        next_round += 1.0
        time.sleep(max(0.0, next_round - time.monotonic()))
    print(json.dumps({"mode": "churn", "ok": ok, "failed": fail, "errors": errors}), flush=True)
    return 0 if fail == 0 else 1


# ---------------------------------------------------------------- stall ---

TCP_STATES = {1: "ESTABLISHED", 7: "CLOSE", 8: "CLOSE_WAIT"}


def tcp_state(s):
    try:
        info = s.getsockopt(socket.IPPROTO_TCP, socket.TCP_INFO, 8)
        return info[0]
    except OSError:
        return 7


def drain_until_closed(s, seconds):
    """After the server should have cut us: read everything for up to `seconds`.
    Returns 'eof', 'reset' or 'open' (still streaming: not cut)."""
    s.setblocking(False)
    end = time.monotonic() + seconds
    sel = selectors.DefaultSelector()
    sel.register(s, selectors.EVENT_READ)
    try:
        while time.monotonic() < end:
            for _ in sel.select(0.1):
                try:
                    if not s.recv(1 << 16):
                        return "eof"
                except BlockingIOError:
                    pass
                except ConnectionResetError:
                    return "reset"
        return "open"
    finally:
        sel.close()


def mode_stall(a):
    """--count clients subscribe to every avatar in MAT43_F32 with a small receive
    buffer and never read. The server must cut each (write stall / drops /
    budget); a cut one is replaced so there are always --count."""
    slots = [None] * a.count  # (socket, connected_at)
    connects = cut = not_cut = errors = 0
    lifetimes = []
    end = time.monotonic() + a.seconds
    while time.monotonic() < end:
        now = time.monotonic()
        for i, slot in enumerate(slots):
            if slot is not None:
                s, t0 = slot
                st = tcp_state(s)
                age = now - t0
                if st != 1 or age >= a.check_after:
                    # Closed (RST seen) or old enough that it must have been cut:
                    # read what is left to see the server's close.
                    verdict = "reset" if st == 7 else drain_until_closed(s, a.drain_s)
                    if verdict == "open":
                        not_cut += 1
                        log(f"stall client {i} still open after {age + a.drain_s:.1f} s")
                    else:
                        cut += 1
                        lifetimes.append(round(age, 1))
                    s.close()
                    slots[i] = None
            if slots[i] is None and time.monotonic() < end:
                try:
                    c = Conn(a.port, rcvbuf=4096, timeout=3.0)
                    c.handshake(3.0)
                    c.send(control({"type": "subscribe", "id": 1, "avatars": "*", "encoding": "MAT43_F32"}))
                    slots[i] = (c.s, time.monotonic())
                    connects += 1
                except Exception as e:  # noqa: BLE001
                    errors += 1
                    log(f"stall connect failed: {e}")
        time.sleep(0.5)
    for slot in slots:
        if slot:
            slot[0].close()
    print(json.dumps({"mode": "stall", "connects": connects, "cut_by_server": cut, "not_cut": not_cut,
                      "connect_errors": errors,
                      "lifetime_s_min": min(lifetimes, default=None),
                      "lifetime_s_max": max(lifetimes, default=None)}), flush=True)
    return 0 if not_cut == 0 and errors == 0 else 1


# -------------------------------------------------------------- garbage ---

def nested_json(size):
    depth = (size - 16) // 2
    return ("[" * depth + "]" * depth).encode()


def garbage_payloads(rng):
    """(name, bytes, needs_hello). Each is sent on a fresh connection."""
    yield "random_bytes", bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 4096))), False
    yield "bad_magic", msg(T_HELLO, struct.pack("<IHHB", 0xDEADBEEF, 1, 1, 0)), False
    yield "bad_version", hello(vmin=7, vmax=9), False
    yield "unknown_type", header(4, 99) + b"abcd", True
    yield "bad_reserved", header(2, T_CONTROL, reserved=1) + b"{}", True
    yield "oversized_length", header(0xFFFFFFF0, T_CONTROL), True
    yield "just_over_64KiB", header(65537, T_CONTROL), True
    yield "non_json_control", msg(T_CONTROL, b"this is not json {"), True
    yield "json_not_object", msg(T_CONTROL, b"[1,2,3]"), True
    yield "nested_json_64KiB", msg(T_CONTROL, nested_json(65536)), True
    yield "nested_object_64KiB", msg(T_CONTROL, b'{"a":' * 10000 + b"1" + b"}" * 10000), True
    yield "pose_from_client", msg(T_POSE, b"\0" * 28), True
    yield "truncated_hello", header(20, T_HELLO) + b"\x50\x43", False
    yield "bad_utf8_control", msg(T_CONTROL, b'{"type":"\xff\xfe"}'), True


def garbage_one(port, name, data, needs_hello):
    """One hostile connection; returns what the server did."""
    c = None
    wait = 7.0 if name == "truncated_hello" else 3.0  # the HELLO deadline is 5 s
    try:
        c = Conn(port, timeout=3.0)
        if needs_hello:
            c.handshake(3.0)
        try:
            c.send(data)
        except (BrokenPipeError, ConnectionResetError):
            pass
        try:
            r = c.read_control(wait)
        except (EOFError, ConnectionResetError):
            return "closed_without_reply"
        except TimeoutError:
            return f"no_reply_{wait:.0f}s"
        except ValueError as e:
            return "bad_server_message:" + str(e)[:60]
        outcome = "error:" + str(r.get("code")) if r.get("type") == "error" else "reply:" + str(r.get("type"))
        try:
            c.read_msg(1.0)
            return outcome + "+still_open"
        except (EOFError, ConnectionResetError):
            return outcome + "+closed"
        except TimeoutError:
            return outcome + "+still_open"
    except Exception as e:  # noqa: BLE001
        return "client_error:" + type(e).__name__
    finally:
        if c:
            c.close()


def mode_garbage(a):
    """One hostile connection every --interval seconds (each in its own thread,
    so a slow one does not slow the rate), cycling through the kinds; after
    each, the server must still accept and answer a `stats` request."""
    import threading
    rng = random.Random(a.seed)
    kinds = list(garbage_payloads(rng))
    results = {}
    lock = threading.Lock()

    def run(name, data, needs_hello):
        outcome = garbage_one(a.port, name, data, needs_hello)
        with lock:
            results.setdefault(name, {})
            results[name][outcome] = results[name].get(outcome, 0) + 1

    threads = []
    end = time.monotonic() + a.seconds
    n = 0
    while time.monotonic() < end and n < a.seconds / a.interval + 5:
        t0 = time.monotonic()
        name, data, needs_hello = kinds[n % len(kinds)]
        if name == "random_bytes":
            data = bytes(rng.getrandbits(8) for _ in range(rng.randrange(1, 4096)))
        n += 1
        t = threading.Thread(target=run, args=(name, data, needs_hello), daemon=True)
        t.start()
        threads.append(t)
        threads = [t for t in threads if t.is_alive()]
        time.sleep(max(0.0, a.interval - (time.monotonic() - t0)))
    for t in threads:
        t.join(10.0)
    alive = True
    try:
        stats_once(a.port)
    except Exception:  # noqa: BLE001
        alive = False
    print(json.dumps({"mode": "garbage", "sent": n, "server_answers_after": alive, "outcomes": results}), flush=True)
    return 0 if alive else 1


# --------------------------------------------------------------- reader ---

class SeqChecker:
    def __init__(self):
        self.last = {}
        self.frames = 0
        self.gaps = 0
        self.max_interval = 0.0
        self.t_last = None
        self.gap_times = []

    def pose(self, body):
        avatar, seq = struct.unpack_from("<II", body, 0)
        now = time.monotonic()
        if self.t_last is not None:
            self.max_interval = max(self.max_interval, now - self.t_last)
        self.t_last = now
        prev = self.last.get(avatar)
        if prev is not None and ((seq - prev) & 0xFFFFFFFF) != 1:
            self.gaps += 1
            if len(self.gap_times) < 20:
                self.gap_times.append((round(now, 2), (seq - prev) & 0xFFFFFFFF))
        self.last[avatar] = seq
        self.frames += 1


def read_stream(c, checker, seconds, stop=lambda: False):
    end = time.monotonic() + seconds
    while time.monotonic() < end and not stop():
        typ, body = c.read_msg(min(5.0, max(0.05, end - time.monotonic() + 0.05)))
        if typ == T_POSE:
            checker.pose(body)


def mode_reader(a):
    c = Conn(a.port)
    c.handshake()
    c.send(control({"type": "subscribe", "id": 1, "avatars": a.avatar, "encoding": a.encoding}))
    chk = SeqChecker()
    err = None
    try:
        read_stream(c, chk, a.seconds)
    except Exception as e:  # noqa: BLE001
        err = f"{type(e).__name__}: {e}"
    c.close()
    print(json.dumps({"mode": "reader", "frames": chk.frames, "gaps": chk.gaps,
                      "max_interval_ms": round(chk.max_interval * 1000, 1), "error": err}), flush=True)
    return 0 if chk.gaps == 0 and err is None and chk.frames > 0 else 1


# ------------------------------------------------------------- pipeline ---

def proc_status(pid):
    out = {}
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                k, _, v = line.partition(":")
                if k in ("VmRSS", "VmHWM"):
                    out[k] = int(v.split()[0]) * 1024
    except OSError:
        pass
    return out


def mode_pipeline(a):
    """The issue-9 attack: --clients connections pipeline --requests subscribe
    requests for a 1000-joint avatar (alternating encodings and spaces) and
    never read, while one reader checks its sequence numbers. The server is
    started here with the given budgets; it is killed as soon as its RSS passes
    --rss-cap-mb (and may be run under `prlimit --as` via --as-limit)."""
    outdir = a.out
    os.makedirs(outdir, exist_ok=True)
    scene = os.path.join(outdir, "attack_scene.json")
    with open(scene, "w") as f:
        json.dump({"avatars": [
            {"name": "big", "file": "builtin:random", "joints": a.joints, "seed": 7},
            {"name": "demo", "file": "builtin:demo"},
        ] + [{"name": f"big-{i}", "file": "builtin:random", "joints": a.joints, "seed": 8 + i}
             for i in range(1, a.big_avatars)]}, f)
    cmd = [a.server_bin, "--config", scene, "--port", "0", "--http-port", "off", "--stats", "1"]
    if a.budgets:
        cmd += ["--memory-budget", a.memory_budget, "--client-budget", a.client_budget]
    if a.as_limit:
        cmd = ["prlimit", f"--as={a.as_limit}", "--"] + cmd
    errlog = open(os.path.join(outdir, f"server-{a.label}.log"), "w")
    srv = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=errlog, text=True)
    line = srv.stdout.readline()
    if not line.startswith("listening on "):
        srv.kill()
        print(json.dumps({"mode": "pipeline", "label": a.label, "error": "server did not start: " + line}))
        return 2
    port = int(line.rsplit(":", 1)[1])
    # Drain the server's stdout (older servers print their stats lines there) so it never blocks on a full pipe.
    stats_path = os.path.join(outdir, f"server-{a.label}.stdout")
    drainer = subprocess.Popen(["cat"], stdin=srv.stdout, stdout=open(stats_path, "w"))
    base = proc_status(srv.pid).get("VmRSS", 0)
    log(f"[{a.label}] server pid {srv.pid} port {port}, RSS {base / 2**20:.1f} MiB")

    reader = Conn(port)
    reader.handshake()
    # A second, independent reader: the reference client's verify (C++), which
    # checks sequence continuity itself.
    verify = None
    if a.client_bin:
        hz = 30
        verify = subprocess.Popen([a.client_bin, "verify", "--port", str(port), "--avatar", "big", "--encoding", "TRS_Q",
                                   "--frames", str(int((a.seconds - 2) * hz)), "--timeout", str(a.seconds + 10),
                                   "--max-tick-skips", "1000000", "--max-gaps", "1000000",
                                   "--max-jitter-mean-ms", "1000", "--max-jitter-p99-ms", "10000", "--json"],
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        time.sleep(0.5)

    combos = [("MAT43_F32", "palette"), ("MAT43_F32", "model"), ("MAT43_F32", "local"),
              ("TRS_F32", "local"), ("TRS_Q", "local")]
    attackers = []
    for i in range(a.clients):
        c = Conn(port, rcvbuf=4096)
        c.handshake()
        names = ["big"] + [f"big-{j}" for j in range(1, a.big_avatars)]
        reqs = b"".join(control({"type": "subscribe", "id": k,
                                 # Odd requests: --dup copies of the big avatar's id (0) in one array.
                                 # --dup 0: every request names the next big avatar (distinct SKELETONs).
                                 "avatars": names[k % len(names)] if a.dup == 0 else
                                 [0] * a.dup if k % 2 else names[(k // 2) % len(names)],
                                 "encoding": combos[k % 5][0], "space": combos[k % 5][1]})
                        for k in range(a.requests))
        c.s.setblocking(False)
        attackers.append({"c": c, "data": memoryview(reqs), "sent": 0, "cut": None})

    # Subscribe the reader last, just before the loop that reads it, so its
    # own setup time cannot show as a gap.
    reader.send(control({"type": "subscribe", "id": 1, "avatars": "big", "encoding": "TRS_Q"}))
    reader.s.setblocking(False)
    chk = SeqChecker()
    rbuf = bytearray()
    peak = base
    samples = []
    killed = None
    t0 = time.monotonic()
    end = t0 + a.seconds
    sel = selectors.DefaultSelector()
    sel.register(reader.s, selectors.EVENT_READ, "reader")
    reader_err = None
    while time.monotonic() < end:
        # Push more pipelined requests (never read anything on these sockets).
        for at in attackers:
            if at["cut"] is None and at["sent"] < len(at["data"]):
                try:
                    at["sent"] += at["c"].s.send(at["data"][at["sent"]:at["sent"] + (1 << 16)])
                except BlockingIOError:
                    pass
                except OSError as e:
                    at["cut"] = (round(time.monotonic() - t0, 2), errno.errorcode.get(e.errno, str(e)))
            elif at["cut"] is None and tcp_state(at["c"].s) == 7:
                at["cut"] = (round(time.monotonic() - t0, 2), "reset")
        for _key, _ in sel.select(0.01):
            try:
                chunk = reader.s.recv(1 << 20)
                if not chunk:
                    reader_err = "server closed the reader"
                    sel.unregister(reader.s)
                    break
                rbuf += chunk
            except BlockingIOError:
                pass
            except OSError as e:
                reader_err = str(e)
                sel.unregister(reader.s)
                break
        while len(rbuf) >= 8:
            length, typ, _ = struct.unpack_from("<IHH", rbuf, 0)
            if len(rbuf) < 8 + length:
                break
            if typ == T_POSE:
                chk.pose(bytes(rbuf[8:8 + 16]))
            del rbuf[:8 + length]
        st = proc_status(srv.pid)
        rss = st.get("VmRSS", 0)
        peak = max(peak, rss, st.get("VmHWM", 0))
        if not samples or time.monotonic() - samples[-1][0] >= 0.5:
            samples.append((time.monotonic(), rss))
        if srv.poll() is not None:
            break
        if rss > a.rss_cap_mb * 2**20:
            killed = f"RSS {rss / 2**20:.0f} MiB > cap {a.rss_cap_mb} MiB at {time.monotonic() - t0:.1f} s"
            log(f"[{a.label}] killing server: {killed}")
            srv.kill()
            break
        if reader_err:
            break
    alive = srv.poll() is None and killed is None
    stats = None
    if alive:
        st = proc_status(srv.pid)
        peak = max(peak, st.get("VmHWM", 0))
        try:
            stats = stats_once(port, 5.0)
        except Exception as e:  # noqa: BLE001
            stats = {"error": str(e)}
    for at in attackers:
        at["c"].close()
    reader.close()
    verify_res = None
    if verify:
        try:
            vout, _ = verify.communicate(timeout=a.seconds + 15)
            vj = json.loads(vout)
            verify_res = {"exit": verify.returncode, "summary": _verify_digest(vj)}
        except Exception as e:  # noqa: BLE001
            verify.kill()
            verify_res = {"error": str(e)[:200]}
    if alive:
        srv.send_signal(signal.SIGTERM)
        try:
            rc = srv.wait(5)
        except subprocess.TimeoutExpired:
            srv.kill()
            rc = "hung on SIGTERM"
    else:
        rc = srv.wait()
    drainer.wait(5)
    errlog.close()
    with open(os.path.join(outdir, f"server-{a.label}.log")) as f:
        reasons = {}
        for line in f:
            r = disconnect_reason(line)
            if r is not None:
                reasons[r] = reasons.get(r, 0) + 1
    res = {
        "mode": "pipeline", "label": a.label, "server": a.server_bin,
        "clients": a.clients, "requests": a.requests, "joints": a.joints, "dup": a.dup,
        "big_avatars": a.big_avatars,
        "budgets": [a.memory_budget, a.client_budget] if a.budgets else None,
        "as_limit": a.as_limit, "seconds": round(time.monotonic() - t0, 1),
        "rss_start_mib": round(base / 2**20, 1), "rss_peak_mib": round(peak / 2**20, 1),
        "alive_at_end": alive, "killed_by_script": killed, "exit": rc,
        "stats_reply": {k: stats.get(k) for k in ("rss_bytes", "clients", "late_ticks", "skipped_ticks",
                                                  "dropped_frames", "error")} if stats else None,
        "reader": {"frames": chk.frames, "gaps": chk.gaps,
                   "gaps_at_s_step": [(round(t - t0, 2), d) for t, d in chk.gap_times], "max_interval_ms": round(chk.max_interval * 1000, 1),
                   "error": reader_err},
        "verify_reader": verify_res,
        "attackers": [{"bytes_sent": at["sent"], "of": len(at["data"]), "cut": at["cut"]} for at in attackers],
        "disconnect_reasons": reasons,
        "rss_mib_every_0_5s": [round(r / 2**20, 1) for _, r in samples][:120],
    }
    print(json.dumps(res), flush=True)
    ok = alive and chk.gaps == 0 and reader_err is None and (verify_res is None or
                                                             verify_res.get("exit") == 0) and (not a.budgets or
                                                            peak <= _size(a.memory_budget) + 20 * 2**20 + base)
    return 0 if ok else 1


def _verify_digest(vj):
    """The continuity figures from `posecast-client verify --json`."""
    av = (vj.get("avatars") or [{}])[0]
    return {"passed": vj.get("passed"), "failures": vj.get("failures"), "reconnects": vj.get("reconnects"),
            "frames": av.get("frames"), "gaps": av.get("gaps"), "tick_skips": av.get("tick_skips"),
            "jitter_p99_ms": av.get("jitter_p99_ms")}


def _size(s):
    units = {"KIB": 1 << 10, "MIB": 1 << 20, "GIB": 1 << 30}
    for u, m in units.items():
        if s.upper().endswith(u):
            return int(s[:-3]) * m
    return int(s)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("mode", choices=["stats", "churn", "stall", "garbage", "reader", "pipeline"])
    p.add_argument("--port", type=int, default=7400)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--rate", type=int, default=5, help="churn: clients per second")
    p.add_argument("--frames", type=int, default=3, help="churn: POSE frames each reads")
    p.add_argument("--count", type=int, default=2, help="stall: never-reading clients kept connected")
    p.add_argument("--check-after", type=float, default=8.0, help="stall: seconds after which it must be cut")
    p.add_argument("--drain-s", type=float, default=3.0)
    p.add_argument("--interval", type=float, default=1.0, help="garbage: seconds between connections")
    p.add_argument("--avatar", default="*")
    p.add_argument("--encoding", default="TRS_Q")
    p.add_argument("--server-bin", default="build/server/posecast-server")
    p.add_argument("--clients", type=int, default=8)
    p.add_argument("--requests", type=int, default=4000)
    p.add_argument("--joints", type=int, default=1000)
    p.add_argument("--dup", type=int, default=1000,
                   help="pipeline: odd requests name the big avatar this many times in one array (duplicates); "
                        "0: every request names the next of --big-avatars instead")
    p.add_argument("--big-avatars", type=int, default=1,
                   help="pipeline: that many 1000-joint avatars; requests cycle through them (so SKELETONs queue)")
    p.add_argument("--client-bin", default="build/client/posecast-client",
                   help="pipeline: also read with `posecast-client verify` (empty: no)")
    p.add_argument("--memory-budget", default="32MiB")
    p.add_argument("--client-budget", default="4MiB")
    p.add_argument("--no-budgets", dest="budgets", action="store_false",
                   help="pipeline: start the server without budget options (an old server has none)")
    p.add_argument("--as-limit", default=None, help="pipeline: run the server under prlimit --as=BYTES")
    p.add_argument("--rss-cap-mb", type=float, default=1000.0)
    p.add_argument("--label", default="new")
    p.add_argument("--out", default="out/attack")
    a = p.parse_args()
    a.seconds = min(a.seconds, 3600.0)
    return {"stats": mode_stats, "churn": mode_churn, "stall": mode_stall, "garbage": mode_garbage,
            "reader": mode_reader, "pipeline": mode_pipeline}[a.mode](a)


if __name__ == "__main__":
    sys.exit(main())
