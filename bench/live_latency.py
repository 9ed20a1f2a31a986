"""Live latency: the simulator at real time on loopback → ``mavhealth listen`` → a receiver; packet-in to
NAMED_VALUE_FLOAT-out latency per filter step and the listener's CPU share of one core.

    python -m bench.live_latency            # 60 s hover, fault at 40 s: bench/results/live_latency.*
    python -m bench.live_latency --quick    # 15 s hover, fault at 10 s: bench/results/live_latency_quick.*

Set-up (all on 127.0.0.1, ports picked by the kernel):

    sitl_stub --speed 1 --out udpout:P1 ──▶ relay (thread) ──▶ mavhealth listen udpin:P2 --gcs udpout:P3
                                     ◀──                 ◀──                                  │
                                                              receiver (thread) on P3 ◀───────┘

The relay is a transparent UDP forwarder in both directions (``listen`` asks the vehicle for streams and
parameters over its input link, so its replies go back to the simulator as they would to a vehicle). For
every ATTITUDE it forwards it keeps the message's ``time_boot_ms`` and ``time.perf_counter()`` taken just
before the ``sendto`` (the packet is decoded after it was sent, so the bench's own parsing is not in the
latency). The receiver timestamps each datagram on ``P3`` with the same clock right after ``recvfrom``.

Matching: the GCS sink sends ``int(t_s * 1000)`` of the estimate's step as the NAMED_VALUE_FLOAT's
``time_boot_ms``, and a step's ``t_s`` is its ATTITUDE's ``time_boot_ms / 1000`` (``ingest/align.py``),
so LOE1 is matched to the forwarded ATTITUDE of the same ``time_boot_ms`` (±1 ms for the float round
trip). ``listen`` runs with ``--rate`` above the ATTITUDE rate (default 100 Hz against 50 Hz), so the
sink's rate limiter lets every step through and every step is measured, not every 5th.

What the latency includes: the relay's ``sendto`` and the loopback socket to ``listen``; pymavlink's
decode and mavhealth's records; alignment, the filter step, health; the sinks in their order — the MCAP
recording, the summary builder, then the GCS sink, which sends LOE1…LOEn first over the input link (back
to the relay) and then to ``--gcs``; the loopback socket to the receiver and the receiver thread's wakeup.
``LOE1`` latency is the first value out; ``LOEn`` latency (the last motor) is when the whole step is out.
The three processes (simulator, this bench, ``listen``) share the machine's cores, so scheduling is in the
numbers as it would be on a ground-station laptop running other work.

CPU: ``utime + stime`` of the ``listen`` process from ``/proc/PID/stat`` over the steady part of the run
(from ``WARMUP_S`` after the first LOE arrived to the last ATTITUDE forwarded), divided by the wall time of
that window: the share of one core. The simulator's share is measured the same way, for context.
"""

from __future__ import annotations

import math
import os
import platform
import re
import select
import shlex
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from bench._common import REPO, add_out, parser, start, write_results  # noqa: E402

SIM_RATES = "att=50,pos=25,servo=25,sys=1,ext=1"  # the simulator's defaults, set explicitly
ATT_HZ = 50.0
LISTEN_RATE_HZ = 100.0  # above ATT_HZ: the GCS sink sends every step
WARMUP_S = 2.0  # after the first LOE: identification and the first sends are not the steady state
MATCH_MS = 1  # int(t_s * 1000) may lose 1 ms to float rounding
BIND_WAIT_S = 20.0  # listen's imports on a busy 2-core machine
ALERT_RE = re.compile(r"Motor (\d+) LOE [-\d.]+ (WARNING|CRITICAL)")
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _mavlink():
    """A MAVLink 2 parser of the ardupilotmega dialect, robust (bad bytes are skipped, never raised)."""
    from pymavlink.dialects.v20 import ardupilotmega

    mav = ardupilotmega.MAVLink(None)
    mav.robust_parsing = True
    return mav


def _udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _free_udp_port() -> int:
    """A port nothing is bound to now, for ``listen`` to bind (the only port the bench cannot hold open:
    a short race, checked by waiting until ``listen`` has it)."""
    with _udp_socket() as s:
        return s.getsockname()[1]


def _udp_bound(port: int) -> bool:
    """Whether some process has a UDP socket bound to ``port`` (``/proc/net/udp``)."""
    want = f":{port:04X}"
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return False
    return any(line.split()[1].endswith(want) for line in lines if len(line.split()) > 1)


def cpu_s(pid: int) -> float | None:
    """CPU time (user + system, s) of process ``pid`` so far; None once it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) ": field 3 (state) is fields[0]
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class Relay(threading.Thread):
    """Forwards every datagram from the simulator to ``listen`` and every one back; keeps, per ATTITUDE
    forwarded, ``time_boot_ms → perf_counter()`` just before its ``sendto``."""

    def __init__(self, listen_port: int, stop: threading.Event):
        super().__init__(name="relay", daemon=True)
        self.vehicle_side = _udp_socket()  # the simulator's udpout sends here
        self.listen_side = _udp_socket()  # what listen sees as the vehicle
        self.port = self.vehicle_side.getsockname()[1]
        self.listen_addr = ("127.0.0.1", listen_port)
        self.stop = stop
        self.attitude: dict[int, float] = {}  # time_boot_ms → forward time
        self.last_attitude_t: float | None = None
        self.forwarded: Counter = Counter()  # message type → count, simulator → listen
        self.returned: Counter = Counter()  # message type → count, listen → simulator
        self.send_errors = 0

    def run(self) -> None:
        to_listen, to_vehicle = _mavlink(), _mavlink()
        vehicle_addr = None
        clock = time.perf_counter
        socks = [self.vehicle_side, self.listen_side]
        while not self.stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.2)
            for s in ready:
                data, addr = s.recvfrom(65536)
                if s is self.vehicle_side:
                    vehicle_addr = addr
                    t = clock()
                    try:
                        self.listen_side.sendto(data, self.listen_addr)
                    except OSError:
                        self.send_errors += 1
                        continue
                    for m in to_listen.parse_buffer(data) or []:
                        kind = m.get_type()
                        self.forwarded[kind] += 1
                        if kind == "ATTITUDE":
                            self.attitude.setdefault(m.time_boot_ms, t)
                            self.last_attitude_t = t
                elif vehicle_addr is not None:
                    try:
                        self.vehicle_side.sendto(data, vehicle_addr)
                    except OSError:
                        self.send_errors += 1
                    for m in to_vehicle.parse_buffer(data) or []:
                        self.returned[m.get_type()] += 1

    def close(self) -> None:
        self.vehicle_side.close()
        self.listen_side.close()


class Receiver(threading.Thread):
    """The ground station: every NAMED_VALUE_FLOAT ``(name, time_boot_ms, value, arrival)`` and STATUSTEXT
    ``(severity, text, arrival)`` that ``listen`` sends to ``--gcs``, arrival by ``perf_counter()`` right
    after ``recvfrom``."""

    def __init__(self, stop: threading.Event):
        super().__init__(name="receiver", daemon=True)
        self.sock = _udp_socket()
        self.port = self.sock.getsockname()[1]
        self.stop = stop
        self.values: list[tuple[str, int, float, float]] = []
        self.texts: list[tuple[int, str, float]] = []
        self.first_value_t: float | None = None

    def run(self) -> None:
        mav = _mavlink()
        clock = time.perf_counter
        while not self.stop.is_set():
            ready, _, _ = select.select([self.sock], [], [], 0.2)
            if not ready:
                continue
            data = self.sock.recv(65536)
            t = clock()
            for m in mav.parse_buffer(data) or []:
                kind = m.get_type()
                if kind == "NAMED_VALUE_FLOAT":
                    self.values.append((m.name, m.time_boot_ms, m.value, t))
                    if self.first_value_t is None:
                        self.first_value_t = t
                elif kind == "STATUSTEXT":
                    self.texts.append((m.severity, m.text, t))

    def close(self) -> None:
        self.sock.close()


def _stop_process(proc: subprocess.Popen | None, sig: int = signal.SIGTERM, wait_s: float = 10.0) -> None:
    """``sig``, then a bounded wait, then SIGKILL: a process of the bench never outlives it."""
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(sig)
    try:
        proc.wait(timeout=wait_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=5)


def percentile(xs: list[float], q: float) -> float:
    """The ``q`` quantile (0–1) of ``xs``, linear between order statistics (numpy's default)."""
    s = sorted(xs)
    k = (len(s) - 1) * q
    lo = math.floor(k)
    hi = min(lo + 1, len(s) - 1)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


def _stats_ms(lat_s: list[float]) -> dict:
    if not lat_s:
        return {"n": 0}
    return {"n": len(lat_s), "p50_ms": round(percentile(lat_s, 0.5) * 1e3, 3),
            "p90_ms": round(percentile(lat_s, 0.9) * 1e3, 3),
            "p99_ms": round(percentile(lat_s, 0.99) * 1e3, 3),
            "max_ms": round(max(lat_s) * 1e3, 3), "mean_ms": round(sum(lat_s) / len(lat_s) * 1e3, 3)}


def _share(samples: list[tuple[float, float]], t0: float, t1: float) -> dict | None:
    """CPU share of one core between the first sample at or after ``t0`` and the last at or before
    ``t1`` (samples: ``(perf_counter, cpu s)``)."""
    inside = [s for s in samples if t0 <= s[0] <= t1]
    if len(inside) < 2 or inside[-1][0] - inside[0][0] <= 0:
        return None
    (ta, ca), (tb, cb) = inside[0], inside[-1]
    return {"share": round((cb - ca) / (tb - ta), 4), "cpu_s": round(cb - ca, 3), "wall_s": round(tb - ta, 2)}


def measure(duration_s: float = 60.0, fault_at_s: float | None = 40.0, rate_hz: float = LISTEN_RATE_HZ,
            seed: int = 0, log=None) -> dict:
    """One run: the simulator flying a ``duration_s`` hover at real time (a 0.4 step fault on motor 1 at
    ``fault_at_s``, None: none) through the relay to ``listen``; the measured numbers as a dict."""
    log = log or (lambda line: print(line, flush=True))
    fault = None if fault_at_s is None else f"1:step:0.4@{fault_at_s:g}"
    stop = threading.Event()
    listen_port = _free_udp_port()
    relay, receiver = Relay(listen_port, stop), Receiver(stop)
    env = {**os.environ, "MAVLINK20": "1"}
    load_at_start = os.getloadavg()
    sim = listen = None
    cpu_listen: list[tuple[float, float]] = []
    cpu_sim: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory(prefix="live_latency") as tmp:
        tmp = Path(tmp)
        listen_cmd = [sys.executable, "-m", "mavhealth", "listen", f"udpin:127.0.0.1:{listen_port}",
                      "--gcs", f"udpout:127.0.0.1:{receiver.port}", "--rate", f"{rate_hz:g}",
                      "--logs", str(tmp), "--name", "live_latency"]
        sim_cmd = [sys.executable, "-m", "sitl_stub", "--out", f"udpout:127.0.0.1:{relay.port}",
                   "--mission", "hover", "--duration", f"{duration_s:g}", "--speed", "1",
                   "--rates", SIM_RATES, "--seed", str(seed), "-q"] + (["--fault", fault] if fault else [])
        listen_out, listen_err = (tmp / "listen.out").open("w+"), (tmp / "listen.err").open("w+")
        sim_err = (tmp / "sim.err").open("w+")
        try:
            relay.start()
            receiver.start()
            listen = subprocess.Popen(listen_cmd, cwd=REPO, env=env, stdout=listen_out, stderr=listen_err,
                                      stdin=subprocess.DEVNULL)
            deadline = time.monotonic() + BIND_WAIT_S
            while not _udp_bound(listen_port):
                if listen.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"mavhealth listen did not bind udp {listen_port} "
                                       f"(exit {listen.poll()})")
                time.sleep(0.05)
            log(f"listen on udp {listen_port} (pid {listen.pid}); simulator → relay {relay.port}; "
                f"receiver {receiver.port}")
            t_sim_start = time.perf_counter()
            sim = subprocess.Popen(sim_cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=sim_err,
                                   stdin=subprocess.DEVNULL)
            sim_deadline = time.monotonic() + duration_s + 30.0
            next_note = time.monotonic() + 10.0
            while sim.poll() is None:
                if time.monotonic() > sim_deadline:
                    raise RuntimeError(f"the simulator did not end within {duration_s + 30:g} s")
                if listen.poll() is not None:
                    raise RuntimeError(f"mavhealth listen exited early ({listen.returncode})")
                now = time.perf_counter()
                for pid, samples in ((listen.pid, cpu_listen), (sim.pid, cpu_sim)):
                    c = cpu_s(pid)
                    if c is not None:
                        samples.append((now, c))
                if time.monotonic() >= next_note:
                    next_note += 10.0
                    log(f"  {now - t_sim_start:5.1f} s: {relay.forwarded['ATTITUDE']} ATTITUDE forwarded, "
                        f"{len(receiver.values)} NAMED_VALUE_FLOAT received")
                time.sleep(0.1)
            t_sim_end = time.perf_counter()
            if sim.returncode != 0:
                raise RuntimeError(f"the simulator exited {sim.returncode}")
            time.sleep(1.0)  # the last steps' values still on their way
            _stop_process(listen)  # SIGTERM: listen finishes its outputs and exits 143
        finally:
            _stop_process(sim, signal.SIGINT, 5.0)
            _stop_process(listen)
            stop.set()
            relay.join(timeout=2)
            receiver.join(timeout=2)
            relay.close()
            receiver.close()
            for f in (listen_out, listen_err, sim_err):
                f.close()
        summary = _read_json(tmp / "live_latency.summary.json")
        stderr = (tmp / "listen.err").read_text()
        stdout = (tmp / "listen.out").read_text()
        sim_stderr = (tmp / "sim.err").read_text()
    return _result(relay, receiver, summary, listen.returncode, stdout, stderr, sim_stderr,
                   cpu_listen, cpu_sim, t_sim_start, t_sim_end, fault_at_s, rate_hz, duration_s,
                   load_at_start, [shlex.join(sim_cmd), shlex.join(listen_cmd)])


def _read_json(path: Path) -> dict:
    import json

    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _result(relay: Relay, receiver: Receiver, summary: dict, listen_rc: int, stdout: str, stderr: str,
            sim_stderr: str, cpu_listen, cpu_sim, t_sim_start: float, t_sim_end: float,
            fault_at_s: float | None, rate_hz: float, duration_s: float, load, commands) -> dict:
    att = relay.attitude
    names = sorted({v[0] for v in receiver.values}, key=lambda n: (len(n), n))
    last_name = names[-1] if names else None
    first: dict[str, dict[int, float]] = {n: {} for n in names}  # name → time_boot_ms → first arrival
    for name, t_ms, _, t in receiver.values:
        first[name].setdefault(t_ms, t)

    offsets: Counter = Counter()  # ATTITUDE time_boot_ms − NAMED_VALUE_FLOAT time_boot_ms, per match

    def forward_time(t_ms: int) -> tuple[int, float] | None:
        for d in (0, MATCH_MS, -MATCH_MS):  # int(t_s * 1000) truncates: the ATTITUDE is at t_ms or t_ms+1
            if t_ms + d in att:
                offsets[d] += 1
                return t_ms + d, att[t_ms + d]
        return None

    rows = []  # (attitude time_boot_ms, LOE1 latency s, LOEn latency s or None)
    unmatched = 0
    for t_ms, t_arr in sorted(first.get("LOE1", {}).items()):
        hit = forward_time(t_ms)
        if hit is None:
            unmatched += 1
            continue
        tb, t_fwd = hit
        t_last = first[last_name].get(t_ms) if last_name else None
        rows.append((tb, t_arr - t_fwd, None if t_last is None else t_last - t_fwd, t_fwd))
    lat1 = [r[1] for r in rows]
    latn = [r[2] for r in rows if r[2] is not None]
    worst = sorted(rows, key=lambda r: -r[1])[:5]

    t_first = receiver.first_value_t
    t_last_att = relay.last_attitude_t or t_sim_end
    steady0 = (t_first + WARMUP_S) if t_first is not None else t_sim_start
    lat_steady = [r[1] for r in rows if r[3] >= steady0]
    cpu_steady = _share(cpu_listen, steady0, t_last_att)
    cpu_whole = _share(cpu_listen, t_sim_start, t_sim_end)
    sim_steady = _share(cpu_sim, steady0, t_last_att)

    # alerts: flight time of arrival = the latest ATTITUDE forwarded before it
    by_time = sorted((t, tb) for tb, t in att.items())
    alerts = []
    for sev, text, t in receiver.texts:
        prior = [tb for tf, tb in by_time if tf <= t]
        flight_s = prior[-1] / 1000.0 if prior else None
        alerts.append({"severity": sev, "text": text, "flight_s": flight_s})
    fault_alert = None
    if fault_at_s is not None:
        for a in alerts:
            m = ALERT_RE.match(a["text"])
            if m and int(m.group(1)) == 1 and a["flight_s"] is not None and a["flight_s"] >= fault_at_s:
                fault_alert = {**a, "after_fault_s": round(a["flight_s"] - fault_at_s, 2)}
                break
    noise = [line for line in stderr.splitlines() if line.strip()]
    return {
        "latency_loe1": _stats_ms(lat1),
        "latency_last_motor": {**_stats_ms(latn), "name": last_name},
        "latency_loe1_steady": _stats_ms(lat_steady),
        "worst_loe1": [{"flight_s": w[0] / 1000.0, "ms": round(w[1] * 1e3, 3)} for w in worst],
        "match_offset_ms": {str(k): v for k, v in sorted(offsets.items())},
        "cpu_listen_steady": cpu_steady, "cpu_listen_whole_run": cpu_whole,
        "cpu_simulator_steady": sim_steady,
        "attitude_forwarded": relay.forwarded["ATTITUDE"],
        "attitude_distinct": len(att),
        "steps_sent_loe1": len(first.get("LOE1", {})),
        "steps_matched": len(rows), "loe1_unmatched": unmatched,
        "summary_estimates": summary.get("estimates"), "summary_verdict": summary.get("verdict"),
        "first_loe_flight_s": rows[0][0] / 1000.0 if rows else None,
        "forwarded_by_type": dict(relay.forwarded), "returned_by_type": dict(relay.returned),
        "relay_send_errors": relay.send_errors,
        "named_value_float": len(receiver.values), "motors": names,
        "alerts": alerts, "fault_alert": fault_alert,
        "listen_exit": listen_rc, "listen_stderr": noise[-20:], "listen_stderr_lines": len(noise),
        "listen_stdout_tail": stdout.splitlines()[-8:],
        "simulator_stderr": [line for line in sim_stderr.splitlines() if line.strip()][-10:],
        "wall_s": round(t_sim_end - t_sim_start, 2),
        "flight_s": duration_s, "fault": None if fault_at_s is None else f"1:step:0.4@{fault_at_s:g}",
        "sim_rates": SIM_RATES, "listen_rate_hz": rate_hz, "warmup_s": WARMUP_S,
        "machine": platform.machine(), "cores": os.cpu_count(), "python": platform.python_version(),
        "loadavg_at_start": [round(x, 2) for x in load], "commands": commands,
    }


def _lines(r: dict, command: str) -> list[str]:
    l1, ln, ls = r["latency_loe1"], r["latency_last_motor"], r["latency_loe1_steady"]
    cpu = r["cpu_listen_steady"] or {}
    whole = r["cpu_listen_whole_run"] or {}
    sim = r["cpu_simulator_steady"] or {}
    fa = r["fault_alert"]
    alert = (f"yes: “{fa['text']}” at {fa['flight_s']:.2f} s of flight, {fa['after_fault_s']} s after the "
             "fault" if fa else ("no fault injected" if r["fault"] is None else "**no** alert on motor 1 "
                                 "after the fault"))
    fwd = r["forwarded_by_type"]
    ret = r["returned_by_type"]
    load = ", ".join(f"{x:g}" for x in r["loadavg_at_start"])
    out = [f"# Live latency: simulator at real time → `mavhealth listen` → receiver "
           f"({r['flight_s']:g} s hover)",
           "", f"Produced by `{command}` on {r['machine']} ({r['cores']} cores, load average {load} at "
           f"start), Python {r['python']}. One run.", "",
           "Latency: from the relay's `sendto` of an ATTITUDE to `listen` to the arrival at the receiver "
           "of the NAMED_VALUE_FLOAT carrying that ATTITUDE's `time_boot_ms`. It includes the loopback "
           "socket into `listen`, pymavlink's decode, mavhealth's records, alignment, the filter step, "
           "health, the MCAP recording and summary builder, the GCS sink's sends (LOE1…LOEn over the input "
           "link back to the relay first, then to `--gcs`) and the loopback socket to the receiver thread. "
           "All three processes (simulator, bench, `listen`) share the machine's cores.", "",
           "| | steps | p50 ms | p90 ms | p99 ms | max ms | mean ms |", "|---|---|---|---|---|---|---|"]
    for label, s in (("LOE1 (first value out), every step", l1),
                     (f"{ln.get('name')} (whole step out), every step", ln),
                     (f"LOE1, steady: from {r['warmup_s']:g} s after the first LOE", ls)):
        if s.get("n"):
            out.append(f"| {label} | {s['n']} | {s['p50_ms']} | {s['p90_ms']} | {s['p99_ms']} | "
                       f"{s['max_ms']} | {s['mean_ms']} |")
    out += ["", f"Target p99 ≤ 5 ms (LOE1): **{'met' if l1.get('n') and l1['p99_ms'] <= 5 else 'not met'}**.",
            "", "Worst LOE1 latencies: " + ", ".join(f"{w['ms']} ms at {w['flight_s']:.2f} s"
                                                       for w in r["worst_loe1"]) + ".", "",
            "| | value |", "|---|---|",
            f"| `listen` CPU, steady ({cpu.get('wall_s')} s from {r['warmup_s']:g} s after the first LOE to "
            f"the last ATTITUDE) | **{cpu.get('share', float('nan')):.1%}** of one core "
            f"({cpu.get('cpu_s')} s CPU) |",
            f"| `listen` CPU, whole flight incl. start-up ({whole.get('wall_s')} s) | "
            f"{whole.get('share', float('nan')):.1%} |",
            f"| simulator CPU, steady | {sim.get('share', float('nan')):.1%} |",
            f"| ATTITUDE forwarded (distinct `time_boot_ms`) | {r['attitude_forwarded']} "
            f"({r['attitude_distinct']}) |",
            f"| steps estimated and sent (distinct LOE1 `time_boot_ms`) | {r['steps_sent_loe1']} |",
            f"| steps matched to an ATTITUDE | {r['steps_matched']} (unmatched {r['loe1_unmatched']}) |",
            f"| estimates in listen's summary | {r['summary_estimates']} (verdict {r['summary_verdict']}) |",
            f"| first LOE at flight time | {r['first_loe_flight_s']} s |",
            "| simulator → listen messages | " + ", ".join(f"{k} {v}" for k, v in sorted(fwd.items())) + " |",
            "| listen → simulator messages | " + ", ".join(f"{k} {v}" for k, v in sorted(ret.items())) + " |",
            f"| rates | simulator `--rates {r['sim_rates']}` (listen asks for its own by "
            f"SET_MESSAGE_INTERVAL, forwarded); listen `--rate {r['listen_rate_hz']:g}` |",
            f"| alert after the fault ({r['fault']}) | {alert} |",
            f"| listen exit code (SIGTERM after the flight: 143) | {r['listen_exit']} |",
            f"| listen stderr lines | {r['listen_stderr_lines']} |",
            f"| wall time of the flight | {r['wall_s']} s |", "",
            "Commands:", "", "```", *r["commands"], "```"]
    if r["listen_stderr"]:
        out += ["", "listen stderr (last lines):", "", "```", *r["listen_stderr"], "```"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__, quick_help="a 15 s flight (fault at 10 s) instead of 60 s (fault at 40 s)")
    ap.add_argument("--rate", type=float, default=LISTEN_RATE_HZ,
                    help=f"listen's --rate, Hz (default {LISTEN_RATE_HZ:g}; at least the ATTITUDE rate, "
                    f"{ATT_HZ:g}, to measure every step)")
    add_out(ap)
    args = ap.parse_args(argv)
    duration, fault_at = (15.0, 10.0) if args.quick else (60.0, 40.0)
    command = "python -m bench.live_latency" + (" --quick" if args.quick else "") + \
        ("" if args.rate == LISTEN_RATE_HZ else f" --rate {args.rate:g}")
    print(f"live latency: {duration:g} s hover at real time, fault 1:step:0.4@{fault_at:g}, "
          f"listen --rate {args.rate:g}")
    try:
        r = measure(duration, fault_at, args.rate)
    except KeyboardInterrupt:  # measure() has stopped its processes on the way out
        print("live latency: interrupted, nothing written", file=sys.stderr)
        return 130
    r["command"] = command
    lines = _lines(r, command)
    print("\n".join(lines[lines.index("| | steps | p50 ms | p90 ms | p99 ms | max ms | mean ms |"):]))
    write_results(args.out, "live_latency_quick" if args.quick else "live_latency", r, lines)
    return 0


if __name__ == "__main__":
    start(main)
