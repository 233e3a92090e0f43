"""``/api/v1/stream`` end to end: a real Uvicorn server, a real control worker, real WebSocket clients
(the set-up is in ``stream_helpers``: the production app with its hub on a source the test controls)."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import os
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from service_helpers import USER_PASSWORD, ctx_of
from stream_helpers import (
    BURST,
    EVENT_LAG_S,
    EXTRA_ORIGIN,
    ServerThread,
    Source,
    collect,
    collect_until,
    events_of,
    fake_record,
    frames_of,
    metric_values,
    open_client,
    publish_jobs,
    rate_hz,
    refused,
    serve,
    wait_for,
    worker_process,
)
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed
from websockets.typing import Origin

from control_core.runtime.shm import SegmentNames, cleanup, segment_names

# --- fixtures -------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def worker() -> Iterator[SegmentNames]:
    with worker_process("m") as (names, _):
        yield names


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, worker: SegmentNames) -> Iterator[ServerThread]:
    with serve(tmp_path_factory.mktemp("stream") / "data", Source(names=worker)) as st:
        # attached, and the worker ticking (its segments exist before it has loaded its model and kernels)
        wait_for(lambda: st.reader.attached and st.reader.latest is not None
                 and int(st.reader.latest.record["tick"]) > 0, "the telemetry reader to attach to the ticking worker")
        yield st


# --- authentication and origin ---------------------------------------------------------------------


def test_first_message_token_authenticates_a_viewer(live: ServerThread) -> None:
    async def scenario() -> tuple[dict[str, Any], list[dict[str, Any]]]:
        ws, hello = await open_client(live, "viewer")
        async with ws:
            # the first frame with records: the worker of the module's first test may still be starting
            return hello, await collect_until(ws, lambda m: m["type"] == "frame" and m["n"] > 0 and m["live"])

    hello, messages = asyncio.run(scenario())
    assert (hello["user"], hello["role"], hello["protocol"]) == ("viewer1", "viewer", 2)
    assert hello["frame_hz"] == 25.0 and "tension_meas_n" in hello["signals"]
    assert messages[-1]["n"] > 0 and messages[-1]["live"]  # the stream after a first-message token: live frames


def test_session_cookie_with_own_origin_authenticates(live: ServerThread) -> None:
    r = httpx.post(live.base + "/api/v1/auth/login", data={"username": "viewer1", "password": USER_PASSWORD})
    assert r.status_code == 200, r.text
    cookie = f"r2r_session={r.cookies['r2r_session']}"

    async def scenario() -> tuple[dict[str, Any], tuple[int, str]]:
        async with connect(live.url, origin=Origin(live.base), additional_headers={"Cookie": cookie},
                           proxy=None) as ws:
            hello = json.loads(await asyncio.wait_for(ws.recv(), 5))
        no_origin = await connect(live.url, additional_headers={"Cookie": cookie}, proxy=None)
        return hello, await refused(no_origin)

    hello, (code, reason) = asyncio.run(scenario())
    assert (hello["type"], hello["user"]) == ("hello", "viewer1")
    assert code == 1008 and "Origin" in reason  # a cookie alone (no Origin) is not enough


def test_listed_extra_origin_is_allowed(live: ServerThread) -> None:
    async def scenario() -> dict[str, Any]:
        ws, hello = await open_client(live, origin=EXTRA_ORIGIN)
        await ws.close()
        return hello

    assert asyncio.run(scenario())["user"] == "viewer1"


def test_token_in_url_is_refused(live: ServerThread) -> None:
    async def scenario() -> tuple[int, str]:
        ws = await connect(f"{live.url}?token={live.tokens['viewer']}", proxy=None)
        return await refused(ws)

    code, reason = asyncio.run(scenario())
    assert code == 1008 and "URL" in reason


def test_wrong_origin_is_refused_even_with_a_valid_token(live: ServerThread) -> None:
    async def scenario(origin: str) -> tuple[int, str]:
        ws = await connect(live.url, origin=Origin(origin), proxy=None)
        with contextlib.suppress(ConnectionClosed):  # the server may have closed already
            await ws.send(json.dumps({"token": live.tokens["viewer"]}))
        return await refused(ws)

    for origin in ("http://evil.example", f"http://127.0.0.1:{live.port + 1}", "null"):
        code, reason = asyncio.run(scenario(origin))
        assert code == 1008 and "origin" in reason, (origin, reason)


def test_bad_first_messages_are_refused(live: ServerThread, monkeypatch: pytest.MonkeyPatch) -> None:
    import backend.api.stream

    monkeypatch.setattr(backend.api.stream, "AUTH_TIMEOUT_S", 0.5)

    async def scenario(first: str | None) -> tuple[int, str]:
        ws = await connect(live.url, proxy=None)
        if first is not None:
            await ws.send(first)
        return await refused(ws)

    assert asyncio.run(scenario(json.dumps({"token": "not.a.token"}))) == (1008, "invalid or expired credentials")
    assert asyncio.run(scenario(json.dumps({"token": live.tokens["viewer"] + "x"})))[0] == 1008
    code, reason = asyncio.run(scenario("hello"))
    assert code == 1008 and "first message" in reason
    code, reason = asyncio.run(scenario(None))
    assert code == 1008 and "timeout" in reason


# --- frames ------------------------------------------------------------------------------------------


def test_frames_arrive_at_frame_rate_and_cover_every_record(live: ServerThread) -> None:
    async def scenario() -> list[dict[str, Any]]:
        ws, _ = await open_client(live)
        async with ws:
            return frames_of(await collect(ws, 3.0))

    frames = [f for f in asyncio.run(scenario()) if f["n"] > 0]
    assert 20.0 <= rate_hz(frames) <= 50.0
    for prev, cur in itertools.pairwise(frames):  # every tick in exactly one frame, in order
        assert cur["tick"][0] == prev["tick"][1] + 1 and cur["skipped"] == 0
    n = sum(f["n"] for f in frames)
    assert n == frames[-1]["tick"][1] - frames[0]["tick"][0] + 1
    assert n / (frames[-1]["t_s"][1] - frames[0]["t_s"][0] + 1e-3) == pytest.approx(1000.0, rel=1e-6)
    for f in frames:
        s = f["signals"]["tension_meas_n"]
        assert s["min"] <= s["last"] <= s["max"]
        assert f["state"] == "idle" and f["run_id"] is None


def test_spike_shows_in_its_frame_max_and_hub_follows_the_source(live: ServerThread, worker: SegmentNames) -> None:
    from control_core.runtime.shm import TelemetryRing

    fake = segment_names(f"r2rsf{os.getpid()}")
    cleanup(fake.all())
    ring = TelemetryRing.create(fake.ring, 8192)
    spike, stop, closed = threading.Event(), threading.Event(), threading.Event()

    def write() -> None:  # ~1 kHz in batches of 5; one record of 42 N when asked, mid-batch
        tick = 0
        while not stop.is_set():
            for i in range(5):
                ring.write(fake_record(tick, 42.0 if spike.is_set() and i == 2 else 1.0))
                if i == 2:
                    spike.clear()
                tick += 1
            time.sleep(0.005)
        ring.close()
        closed.set()

    async def scenario() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        ws, _ = await open_client(live)
        async with ws:
            before = []
            while not any(f.get("run_id") == 99 for f in before):  # the hub re-attached to the fake ring
                before += frames_of(await collect(ws, 0.2))
            spike.set()
            during = frames_of(await collect(ws, 1.0))
            stop.set()
            await asyncio.to_thread(closed.wait, 5)
            after = frames_of(await collect(ws, 2.0))  # the ring is gone: frames say so
            return during, after

    writer = threading.Thread(target=write, daemon=True)
    writer.start()
    live.source.switch(fake)
    try:
        during, after = asyncio.run(scenario())
    finally:
        stop.set()
        writer.join(5)
        live.source.switch(worker)
    spiked = [f for f in during if f["n"] and f["signals"]["tension_meas_n"]["max"] == 42.0]
    assert len(spiked) == 1, [f["signals"]["tension_meas_n"] for f in during if f["n"]]
    s = spiked[0]["signals"]["tension_meas_n"]
    assert s["min"] == 1.0 and spiked[0]["n"] >= 2
    assert spiked[0]["signals"]["tension_true_n"] == {"min": None, "max": None, "last": None}  # NaN → null
    assert all(f["run_id"] == 99 and f["state"] == "running" for f in during if f["n"])
    assert after[-1]["live"] is False and after[-1]["n"] == 0
    wait_for(lambda: live.reader.attached, "the telemetry reader to return to the worker")


# --- fan-out -------------------------------------------------------------------------------------------


def test_a_client_that_never_reads_loses_frames_then_is_closed_when_too_slow_for_events(live: ServerThread) -> None:
    """Frames may be dropped for a slow client, events never: it is closed once it leaves an event
    unread for ``event_lag_s``; a client that keeps up gets every event of a burst and the frame rate."""
    hub = live.hub
    dropped_before, frames_dropped_before = hub.clients_dropped.value("slow"), hub.frames_dropped.value()

    async def scenario() -> tuple[list[dict[str, Any]], float, tuple[int, str]]:
        fast, _ = await open_client(live)
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fill the pipe quickly
        sock.connect(("127.0.0.1", live.port))
        # from now on it never reads (and sends no pings, whose pongs would queue behind the frames)
        slow, _ = await open_client(live, sock=sock, max_queue=1, compression=None, ping_interval=None)
        messages: list[dict[str, Any]] = []
        t0 = time.monotonic()
        while hub.frames_dropped.value() == frames_dropped_before and time.monotonic() - t0 < 60:
            messages += await collect(fast, 0.25)
        frames_dropped_after_s = time.monotonic() - t0
        assert hub.clients_dropped.value("slow") == dropped_before, "frames alone never close a client"
        messages += await collect(fast, 0.5)
        await asyncio.to_thread(publish_jobs, live, BURST)
        while hub.clients_dropped.value("slow") == dropped_before and time.monotonic() - t0 < 60:
            messages += await collect(fast, 0.25)
        messages += await collect(fast, 1.0)
        closed = await refused(slow)  # reads its backlog, then the close frame
        await fast.close()
        return messages, frames_dropped_after_s, closed

    messages, frames_dropped_after_s, (code, reason) = asyncio.run(scenario())
    assert hub.frames_dropped.value() > frames_dropped_before, f"no frame dropped in {frames_dropped_after_s:.1f} s"
    assert hub.clients_dropped.value("slow") == dropped_before + 1
    assert code == 1013 and reason == f"too slow for events: an event unread for more than {EVENT_LAG_S:g} s; reconnect"
    frames = frames_of(messages)
    assert rate_hz(frames) >= 20.0
    assert all(b["seq"] == a["seq"] + 1 for a, b in itertools.pairwise(frames))  # the fast one lost none
    events = events_of(messages)
    assert [e["seq"] for e in events] == list(range(events[0]["seq"], events[0]["seq"] + len(events)))
    jobs = [e["data"]["n"] for e in events if e["topic"] == "job"]
    assert jobs == list(range(BURST)), "every event, in order"


def test_a_slow_reader_gets_every_event_while_its_frames_are_thinned(live: ServerThread,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """A client reading 4 messages a second (a sixth of the frame rate) while an event a second comes:
    its frames are thinned, its events all arrive, in order, with no gap in ``seq``."""
    monkeypatch.setattr(live.hub, "event_lag_s", 10.0)  # the production limit (the module's hub has 1 s)

    async def scenario() -> list[dict[str, Any]]:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect(("127.0.0.1", live.port))
        ws, _ = await open_client(live, sock=sock, max_queue=1, compression=None, ping_interval=None)
        got: list[dict[str, Any]] = []

        def publish_slowly() -> None:
            for _ in range(8):
                publish_jobs(live, 1)
                time.sleep(1.0)

        publisher = asyncio.ensure_future(asyncio.to_thread(publish_slowly))
        end = time.monotonic() + 9.0
        while time.monotonic() < end:
            got.append(json.loads(await asyncio.wait_for(ws.recv(), 10)))
            await asyncio.sleep(0.25)
        await publisher
        while len([m for m in events_of(got) if m["topic"] == "job"]) < 8:
            got.append(json.loads(await asyncio.wait_for(ws.recv(), 10)))  # then catches up: the socket
        got += await collect(ws, 1.0)  # buffers held the oldest frames; the newest come after the gap
        await ws.close()
        return got

    got = asyncio.run(scenario())
    frames = frames_of(got)
    gaps = sum(b["seq"] - a["seq"] - 1 for a, b in itertools.pairwise(frames))
    assert gaps > 0, "frames were dropped for the slow reader"
    events = events_of(got)
    assert [e["seq"] for e in events] == list(range(1, len(events) + 1)), "events: no gap"
    assert [e["data"]["n"] for e in events if e["topic"] == "job"] == [0] * 8


# --- events and metrics -------------------------------------------------------------------------------


def test_a_late_client_gets_the_line_state_and_the_standing_alarms_first(live: ServerThread) -> None:
    ctx = ctx_of(live.app)
    first = ctx.alarms.raise_alarm("tension_high", "Tension high: 1.62 N, limit 1.50 N")
    second = ctx.alarms.raise_alarm("db_error", "Telemetry cannot be written to the database (disk I/O error)")
    assert first is not None and second is not None
    headers = {"Authorization": f"Bearer {live.tokens['operator']}"}

    async def scenario() -> tuple[list[dict[str, Any]], list[dict[str, Any]], list[dict[str, Any]]]:
        ws, hello = await open_client(live)
        assert hello["protocol"] == 2 and hello["topics"] == ["frames", "state", "alarm", "run", "job", "model"]
        assert "never dropped" in hello["delivery"]["events"] and "may be dropped" in hello["delivery"]["frames"]
        async with ws:
            snapshot = [json.loads(await asyncio.wait_for(ws.recv(), 5)) for _ in range(3)]
            async with httpx.AsyncClient(base_url=live.base, headers=headers) as http:
                assert (await http.post(f"/api/v1/alarms/{first.id}/ack")).status_code == 200
            after = events_of(await collect(ws, 0.5))
            await ws.send(json.dumps({"subscribe": ["alarm"]}))
            await ws.send(json.dumps({"subscribe": ["alarms"]}))
            await ws.send("not json")
            narrowed = await collect(ws, 0.5)
            await ws.send(json.dumps({"subscribe": ["frames", "state", "alarm"]}))
            widened = await collect(ws, 0.5)
        for alarm in (first, second):
            ctx.alarms.clear(alarm.id)
        ctx.alarms.acknowledge(second.id, "tester", None)
        return snapshot, after, narrowed + widened

    snapshot, after, later = asyncio.run(scenario())
    assert [(m["type"], m["seq"], m["topic"]) for m in snapshot] == [("event", 1, "state"), ("event", 2, "alarm"),
                                                                     ("event", 3, "alarm")]
    state = snapshot[0]["data"]
    assert (state["state"], state["cause"], state["previous"], state["run_id"]) == ("idle", "snapshot", None, None)
    assert [(m["data"]["action"], m["data"]["id"], m["data"]["state"]) for m in snapshot[1:]] == [
        ("snapshot", first.id, "active_unacked"), ("snapshot", second.id, "active_unacked")]
    assert snapshot[0]["ts"].endswith("Z")
    assert [(e["seq"], e["data"]["action"], e["data"]["id"], e["data"]["acked_by"]) for e in after] == [
        (4, "acknowledged", first.id, "operator1")]
    controls = [{k: v for k, v in m.items() if k != "_t"} for m in later if m["type"] in ("subscribed", "error")]
    assert controls[0] == {"type": "subscribed", "topics": ["alarm"]}
    assert controls[1]["type"] == "error" and "unknown topic 'alarms'" in controls[1]["detail"]
    assert controls[2]["type"] == "error" and controls[3] == {"type": "subscribed",
                                                              "topics": ["frames", "state", "alarm"]}
    j, i = (n for n, m in enumerate(later) if m["type"] == "subscribed")  # the two confirmations
    assert not frames_of(later[j:i]), "no frame after the confirmation while only alarm is subscribed"
    (resent,) = events_of(later[i:])  # state added back: its snapshot again, numbered on
    assert (resent["seq"], resent["topic"], resent["data"]["cause"]) == (5, "state", "snapshot")
    assert frames_of(later[i:])


def test_metrics_expose_the_stream_counters(live: ServerThread) -> None:
    async def scenario() -> dict[str, float]:
        ws, _ = await open_client(live)
        async with ws:
            await collect(ws, 0.5)
            async with httpx.AsyncClient() as http:
                r = await http.get(live.base + "/metrics")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
        return metric_values(r.text)

    m = asyncio.run(scenario())
    assert m["r2r_stream_live"] == 1
    assert m["r2r_stream_clients"] == 1 and m["r2r_stream_frames_sent_total"] >= 10
    assert 'r2r_stream_clients_dropped_total{reason="slow"}' in m
    assert any(k.startswith("r2r_http_requests_total{") for k in m)  # the request metrics are still there


def test_default_hub_follows_the_supervised_worker_and_metrics_show_its_timing(tmp_path: Path) -> None:
    """``r2r serve``'s own wiring: the telemetry reader finds the worker through the supervisor, the hub gets
    its records, and ``/metrics`` shows the worker's timing from the supervisor's status reads."""
    with serve(tmp_path / "data", None) as st:
        wait_for(lambda: st.reader.attached, "the telemetry reader to attach to the supervised worker", 40)

        async def scenario() -> list[dict[str, Any]]:
            ws, _ = await open_client(st)
            async with ws:
                return frames_of(await collect(ws, 1.0))

        frames = [f for f in asyncio.run(scenario()) if f["n"]]
        m = metric_values(httpx.get(st.base + "/metrics").text)
    assert 0 < m["r2r_worker_tick_compute_p50_us"] <= m["r2r_worker_tick_compute_p99_us"] \
        <= m["r2r_worker_tick_compute_max_us"]
    assert m["r2r_worker_lateness_p99_us"] >= 0 and m["r2r_worker_deadline_misses"] >= 0
    assert m["r2r_worker_tick"] > 0 and m["r2r_recorder_skipped_records"] == 0
    assert len(frames) >= 20 and all(f["live"] for f in frames)
