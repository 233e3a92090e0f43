"""Load test of the live stream and the REST API together (not a test; numbers for docs/BENCHMARKS.md).

Starts ``r2r serve`` on a free loopback port with a temporary data dir (its own worker, SQLite file
and recorder), logs in as the bootstrap admin, optionally starts a run, then for ``--duration``
seconds runs ``--clients`` WebSocket clients on ``/api/v1/stream`` (in a child process, so that
parsing their frames does not share a GIL with the poller) and one client polling
``GET /api/v1/line`` at ``--poll-hz`` (in this process, one request at a time, on a fixed
schedule). It stops by itself and prints frames/s per client (min, median, and the worst 1-second
window), API latency p50/p99/max, and the server's own view from ``/metrics``. Run from the project
root::

    .venv/bin/python benchmarks/load_stream.py [--clients 20] [--duration 60] [--poll-hz 10] [--idle] [--json]

Targets (issue 6): every client ≥ 20 frames/s, API p99 < 50 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import itertools
import json
import math
import os
import secrets
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def percentile(values: list[float], q: float) -> float:
    """The ``q`` quantile (0–1) by the nearest-rank method."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, max(0, math.ceil(q * len(ordered)) - 1))]


def metric_values(text: str) -> dict[str, float]:
    out: dict[str, float] = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            out[name] = float(value)
    return out


def cpu_s(pid: int) -> float:
    """User + system CPU time of ``pid`` and its reaped children [s] (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(x) for x in fields[11:15]) / os.sysconf("SC_CLK_TCK")


# --- the WebSocket clients (child process) -----------------------------------------------------------


async def one_client(url: str, token: str, start_at: float, end_at: float) -> dict[str, Any]:
    from datetime import datetime

    from websockets.asyncio.client import connect
    from websockets.exceptions import ConnectionClosed

    arrivals: list[float] = []
    event_latency_ms: list[float] = []
    live = 0
    closed: tuple[int | None, str] | None = None
    try:
        async with connect(url, proxy=None, max_size=2**20) as ws:
            await ws.send(json.dumps({"token": token}))
            hello = json.loads(await asyncio.wait_for(ws.recv(), 10))
            if hello.get("type") != "hello":
                raise RuntimeError(f"not accepted: {hello}")
            while (left := end_at - time.monotonic()) > 0:
                try:
                    raw = await asyncio.wait_for(ws.recv(), left)
                except TimeoutError:
                    break
                now = time.monotonic()
                msg = json.loads(raw)
                if msg["type"] == "frame" and now >= start_at:
                    arrivals.append(now)
                    live += msg["n"] > 0
                elif msg["type"] == "event" and now >= start_at and "at" in msg:
                    sent = datetime.fromisoformat(msg["at"].replace("Z", "+00:00")).timestamp()
                    event_latency_ms.append(1e3 * (time.time() - sent))
    except ConnectionClosed as exc:  # shed by the server (too many connections, or too slow)
        closed = (exc.rcvd.code if exc.rcvd else None, exc.rcvd.reason if exc.rcvd else "")
    window = end_at - start_at
    per_second = [0] * max(1, int(window))
    for t in arrivals:
        per_second[min(len(per_second) - 1, int(t - start_at))] += 1
    gaps = [(b - a, a - start_at) for a, b in itertools.pairwise(arrivals)] or [(window, 0.0)]
    worst_gap = max(gaps)
    return {"frames": len(arrivals), "frames_with_data": live, "frames_per_s": len(arrivals) / window,
            "worst_1s_window": min(per_second), "max_gap_ms": 1e3 * worst_gap[0], "max_gap_at_s": worst_gap[1],
            "event_latency_ms": event_latency_ms, "closed": closed}


async def run_clients(url: str, token: str, clients: int, duration_s: float) -> list[dict[str, Any]]:
    start_at = time.monotonic() + 2.0  # connect everyone first, then measure
    end_at = start_at + duration_s
    return list(await asyncio.gather(*(one_client(url, token, start_at, end_at) for _ in range(clients))))


def clients_main(args: argparse.Namespace) -> int:
    token = sys.stdin.readline().strip()  # never on the command line (visible in ps)
    results = asyncio.run(run_clients(args.url, token, args.clients, args.duration))
    print(json.dumps(results))
    return 0


# --- the orchestrator --------------------------------------------------------------------------------


def r2r_command() -> list[str]:
    exe = Path(sys.executable).with_name("r2r")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "backend.cli"]


def wait_healthy(base: str, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"r2r serve exited with {proc.returncode}")
        try:
            r = httpx.get(base + "/api/v1/health", timeout=1.0)
            body: dict[str, Any] = r.json()
            if r.status_code == 200 and body.get("worker", {}).get("alive"):
                return body
        except (httpx.TransportError, ValueError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"r2r serve not healthy with a live worker within {timeout_s} s")


def poll(base: str, headers: dict[str, str], path: str, hz: float, start_at: float,
         end_at: float) -> list[tuple[float, float]]:
    """``GET path`` at ``hz`` on a drift-free schedule: (latency [s], sent at [s into the window]) of each
    request inside the window."""
    latencies: list[tuple[float, float]] = []
    with httpx.Client(base_url=base, headers=headers, timeout=5.0) as http:
        next_t = time.monotonic()
        while (now := time.monotonic()) < end_at:
            if now < next_t:
                time.sleep(next_t - now)
            t0 = time.perf_counter()
            r = http.get(path)
            dt = time.perf_counter() - t0
            if r.status_code != 200:  # shed (503 past R2R_HTTP_MAX_CONNECTIONS) or broken: counted as NaN
                dt = math.nan
            if (sent_at := time.monotonic() - dt - start_at) >= 0:
                latencies.append((dt, sent_at))
            next_t += 1.0 / hz
    return latencies


def toggle_models(base: str, headers: dict[str, str], hz: float, end_at: float) -> None:
    """Activate the registered models in turn (each activation is a ``model`` event to every client)."""
    with httpx.Client(base_url=base, headers=headers, timeout=10.0) as http:
        ids = [m["id"] for m in http.get("/api/v1/models").json()]
        for k in itertools.count():
            if time.monotonic() >= end_at or len(ids) < 2:
                return
            http.post(f"/api/v1/models/{ids[k % len(ids)]}/activate")
            time.sleep(1.0 / hz)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clients", type=int, default=20)
    p.add_argument("--duration", type=float, default=60.0, help="measured seconds (max 600)")
    p.add_argument("--recipe", default="paper-fig9", help="the run's recipe (unless --idle)")
    p.add_argument("--poll-hz", type=float, default=10.0)
    p.add_argument("--poll-path", default="/api/v1/line")
    p.add_argument("--idle", action="store_true", help="do not start a run (the line stays idle)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--env", action="append", default=[], metavar="R2R_X=V", help="a setting for the service")
    p.add_argument("--events-hz", type=float, default=0.0,
                   help="idle line only: activate the two shipped models in turn at this rate, so every client "
                        "gets model events (their latency is measured)")
    p.add_argument("--role", choices=("main", "clients"), default="main", help=argparse.SUPPRESS)
    p.add_argument("--url", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.role == "clients":
        return clients_main(args)
    if not (1 <= args.clients <= 1000 and 1 <= args.duration <= 600 and 0.1 <= args.poll_hz <= 100):
        p.error("need 1 <= --clients <= 1000, 1 <= --duration <= 600, 0.1 <= --poll-hz <= 100")

    port, password = free_port(), secrets.token_urlsafe(16)
    base, ws_url = f"http://127.0.0.1:{port}", f"ws://127.0.0.1:{port}/api/v1/stream"
    with tempfile.TemporaryDirectory(prefix="r2r-load-") as tmp:
        env = {k: v for k, v in os.environ.items() if not k.startswith("R2R_")}
        env.update(R2R_DATA_DIR=str(Path(tmp) / "data"), R2R_ADMIN_PASSWORD=password, R2R_OPCUA_ENABLED="false",
                   R2R_TWIN_ENABLED="false")
        env.update(dict(item.split("=", 1) for item in args.env))
        log = (Path(tmp) / "serve.log").open("w")
        server = subprocess.Popen([*r2r_command(), "serve", "--host", "127.0.0.1", "--port", str(port)], cwd=REPO,
                                  env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            health = wait_healthy(base, server)
            r = httpx.post(base + "/api/v1/auth/token", data={"username": "admin", "password": password})
            r.raise_for_status()
            token = r.json()["access_token"]
            headers = {"Authorization": f"Bearer {token}"}
            run_note = "idle line"
            if not args.idle:
                r = httpx.post(base + "/api/v1/line/start", json={"recipe": args.recipe}, headers=headers)
                run_note = f"run {r.json().get('run_id')} of {args.recipe}" if r.status_code == 202 else \
                    f"start refused ({r.status_code} {r.text[:120]}); idle line"
            before = metric_values(httpx.get(base + "/metrics").text)
            worker_pid = int(health["worker"]["pid"])
            cpu0, wcpu0, wall0 = cpu_s(server.pid), cpu_s(worker_pid), time.monotonic()
            clients = subprocess.Popen([sys.executable, __file__, "--role", "clients", "--url", ws_url,
                                        "--clients", str(args.clients), "--duration", str(args.duration)],
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, cwd=REPO)
            if clients.stdin is not None:
                clients.stdin.write(token.encode() + b"\n")
                clients.stdin.close()
            start_at = time.monotonic() + 2.5  # the children measure from ~2 s after they start
            toggler = None
            if args.events_hz > 0 and args.idle:
                import threading

                toggler = threading.Thread(target=toggle_models, args=(base, headers, args.events_hz,
                                                                       start_at + args.duration), daemon=True)
                toggler.start()
            timed = poll(base, headers, args.poll_path, args.poll_hz, start_at, start_at + args.duration)
            if toggler is not None:
                toggler.join(10)
            out = clients.stdout.read() if clients.stdout is not None else b""
            clients.wait(60)
            if clients.returncode != 0:
                raise RuntimeError(f"stream clients failed with {clients.returncode}")
            wall = time.monotonic() - wall0
            cpu, worker_cpu = (cpu_s(server.pid) - cpu0) / wall, (cpu_s(worker_pid) - wcpu0) / wall
            after = metric_values(httpx.get(base + "/metrics").text)
            line_state = httpx.get(base + "/api/v1/line", headers=headers).json().get("state")
        finally:
            if server.poll() is None:
                os.killpg(server.pid, signal.SIGTERM)
                try:
                    server.wait(20)
                except subprocess.TimeoutExpired:
                    os.killpg(server.pid, signal.SIGKILL)
                    server.wait(5)
            log.close()

    per_client: list[dict[str, Any]] = json.loads(out)
    failed = sum(1 for dt, _ in timed if math.isnan(dt))
    timed = [(dt, at) for dt, at in timed if not math.isnan(dt)] or [(math.nan, 0.0)]
    latencies = [dt for dt, _ in timed]
    slowest = max(timed)
    shed = [c["closed"] for c in per_client if c["closed"] is not None]
    kept = [c for c in per_client if c["closed"] is None] or per_client
    rates = [c["frames_per_s"] for c in kept]
    events = [x for c in per_client for x in c["event_latency_ms"]]
    route = f'{{method="GET",route="{args.poll_path}"}}'
    result = {
        "clients": args.clients, "duration_s": args.duration, "poll_hz": args.poll_hz, "poll_path": args.poll_path,
        "line": run_note, "line_state_at_end": line_state,
        "frames_per_s": {"min": min(rates), "median": statistics.median(rates), "max": max(rates)},
        "clients_refused_or_dropped": len(shed), "close_reasons": sorted({f"{c} {r}" for c, r in shed}),
        "event_latency_ms": {"n": len(events), "p50": percentile(events, 0.5) if events else None,
                             "p99": percentile(events, 0.99) if events else None},
        "worst_1s_window_frames": min(c["worst_1s_window"] for c in kept),
        "max_frame_gap_ms": max(c["max_gap_ms"] for c in per_client),
        "max_frame_gap_at_s": sorted({round(c["max_gap_at_s"], 1) for c in per_client}),
        "frames_with_data_pct": 100.0 * sum(c["frames_with_data"] for c in per_client)
        / max(1, sum(c["frames"] for c in per_client)),
        "api_failed_requests": failed,
        "api_latency_ms": {"n": len(latencies), "p50": 1e3 * percentile(latencies, 0.5),
                           "p99": 1e3 * percentile(latencies, 0.99), "max": 1e3 * slowest[0],
                           "max_at_s": round(slowest[1], 1)},
        "server": {
            "cpu_cores": cpu, "worker_cpu_cores": worker_cpu,
            "stream_clients_dropped": after.get('r2r_stream_clients_dropped_total{reason="slow"}', 0.0)
            - before.get('r2r_stream_clients_dropped_total{reason="slow"}', 0.0),
            "stream_frames_sent": after.get("r2r_stream_frames_sent_total", 0.0)
            - before.get("r2r_stream_frames_sent_total", 0.0),
            "api_mean_ms": 1e3 * (after.get(f"r2r_http_request_duration_seconds_sum{route}", 0.0)
                                  - before.get(f"r2r_http_request_duration_seconds_sum{route}", 0.0))
            / max(1.0, after.get(f"r2r_http_request_duration_seconds_count{route}", 0.0)
                  - before.get(f"r2r_http_request_duration_seconds_count{route}", 0.0)),
            "worker_tick_compute_p99_us": after.get("r2r_worker_tick_compute_p99_us"),
            "worker_lateness_p99_us": after.get("r2r_worker_lateness_p99_us"),
            "worker_deadline_misses": after.get("r2r_worker_deadline_misses"),
        },
        "targets_met": min(rates) >= 20.0 and percentile(latencies, 0.99) < 0.050,
    }
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        f, a, s = result["frames_per_s"], result["api_latency_ms"], result["server"]
        print(f"{args.clients} stream clients + GET {args.poll_path} at {args.poll_hz:g} Hz for {args.duration:g} s "
              f"({run_note}; line {line_state} at the end)")
        print(f"  frames/s per client: min {f['min']:.2f}  median {f['median']:.2f}  max {f['max']:.2f}; "
              f"worst 1-s window {result['worst_1s_window_frames']} frames; "
              f"max gap {result['max_frame_gap_ms']:.0f} ms; "
              f"{result['frames_with_data_pct']:.1f}% frames with data")
        print(f"  API latency ({a['n']} requests): p50 {a['p50']:.2f} ms  p99 {a['p99']:.2f} ms  max {a['max']:.2f} ms "
              f"(server-side mean {s['api_mean_ms']:.2f} ms)")
        print(f"  server: {s['cpu_cores']:.2f} cores (worker {s['worker_cpu_cores']:.2f}); "
              f"{s['stream_clients_dropped']:.0f} clients dropped; "
              f"worker tick p99 {s['worker_tick_compute_p99_us']} µs, lateness p99 {s['worker_lateness_p99_us']} µs, "
              f"deadline misses {s['worker_deadline_misses']}")
        verdict = "met" if result["targets_met"] else "NOT met"
        print(f"  targets (≥ 20 frames/s every client, API p99 < 50 ms): {verdict}")
    return 0 if result["targets_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
