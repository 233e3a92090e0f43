"""Helpers of the ``/api/v1/stream`` tests (a unique module name: ``conftest`` is taken several times).

The server (a thread of this process, on a socket bound to a free loopback port) runs the production
app (``create_app``, real lifespan, real SQLite file) with its stream hub pointed at a :class:`Source`
the test controls, so a test can switch the hub between a real worker's ring and a fake ring it
writes itself (a known spike), and can read the hub's counters. The clients are ``websockets``
clients over TCP; the worker is ``python -m control_core.worker`` at 1 kHz real time.
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import uvicorn
from fastapi import FastAPI
from service_helpers import ADMIN_PASSWORD, USER_PASSWORD, cheap_passwords, ctx_of
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed
from websockets.typing import Origin

from backend.app import create_app
from backend.line.service import NoWorkerLineService
from backend.roles import Role
from backend.security import users
from backend.settings import Settings
from backend.telemetry.hub import StreamHub
from backend.telemetry.reader import TelemetryReader
from control_core.errors import SharedMemoryError
from control_core.runtime.shm import RingReader, SegmentNames, StatusBlock, cleanup, segment_names
from control_core.runtime.telemetry import LineState, empty_records

REPO = Path(__file__).resolve().parents[2]
EXTRA_ORIGIN = "http://hmi.example:8080"
FRAME_QUEUE, EVENT_LAG_S = 16, 1.0
"""The test hub's per-client limits: frames waiting, how long an event may wait unread [s]."""
SERVER_SNDBUF = 32 * 1024


@dataclass
class Source:
    """The supervisor as the telemetry reader sees it: segment names and a generation the test can change."""

    names: SegmentNames | None = None
    generation: int = 0

    @property
    def alive(self) -> bool:
        return self.names is not None

    @property
    def segment_names(self) -> SegmentNames | None:
        return self.names

    def switch(self, names: SegmentNames | None) -> None:
        self.names = names
        self.generation += 1


@dataclass
class ServerThread:
    app: FastAPI
    source: Source
    port: int
    server: uvicorn.Server
    thread: threading.Thread
    tokens: dict[str, str] = field(default_factory=dict)

    @property
    def hub(self) -> StreamHub:
        return ctx_of(self.app).telemetry.hub

    @property
    def reader(self) -> TelemetryReader:
        reader = ctx_of(self.app).telemetry.reader
        assert reader is not None, "this app reads no telemetry"
        return reader

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/api/v1/stream"

    @property
    def base(self) -> str:
        return f"http://127.0.0.1:{self.port}"


def _settings(data_dir: Path, **test_limits: object) -> Settings:
    with pytest.MonkeyPatch.context() as mp:  # the developer's R2R_* variables must not leak in
        for key in [k for k in os.environ if k.startswith("R2R_")]:
            mp.delenv(key)
        return Settings(data_dir=data_dir, admin_password=ADMIN_PASSWORD, ws_allowed_origins=[EXTRA_ORIGIN],
                        opcua_enabled=False, **test_limits)  # OPC UA has tests of its own (test_opcua_*.py)


@contextmanager
def serve(data_dir: Path, source: Source | None) -> Iterator[ServerThread]:
    """The app on a real Uvicorn server (a thread, a socket bound to a free loopback port).

    With a ``source`` the app runs without its own worker and its telemetry reader reads what ``source``
    names (with the test's small per-client limits); with None it is the app as ``r2r serve`` builds it
    (supervised worker).
    """
    if source is None:
        source = Source()
        settings = _settings(data_dir)
        app = create_app(settings, passwords=cheap_passwords())
    else:
        settings = _settings(data_dir, stream_frame_queue=FRAME_QUEUE, stream_event_lag_s=EVENT_LAG_S)
        app = create_app(settings, passwords=cheap_passwords(), line=NoWorkerLineService(settings.plant),
                         telemetry_source=source)
    ctx = ctx_of(app)
    sock = socket.socket()
    # Accepted sockets inherit a fixed send buffer (no autotuning up to megabytes), so a client that
    # stops reading fills its pipe in seconds; a fast client on loopback never comes near it.
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SERVER_SNDBUF)
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise AssertionError("uvicorn did not start")
        time.sleep(0.02)
    st = ServerThread(app=app, source=source, port=port, server=server, thread=thread)
    with ctx.sessions() as session:
        for role in (Role.VIEWER, Role.OPERATOR):
            user = users.create_user(session, ctx.passwords, f"{role.value}1", USER_PASSWORD, role)
            st.tokens[role.value] = ctx.auth.access_token(user)
    try:
        yield st
    finally:
        server.should_exit = True
        thread.join(15)
        sock.close()


@contextmanager
def worker_process(tag: str) -> Iterator[tuple[SegmentNames, subprocess.Popen[bytes]]]:
    """``python -m control_core.worker`` at 1 kHz real time; yields once its segments can be attached."""
    names = segment_names(f"r2rst{os.getpid()}{tag}")
    cleanup(names.all())
    proc = subprocess.Popen([sys.executable, "-m", "control_core.worker", "--prefix", names.ring[:-5],
                             "--pacing", "realtime", "--spin-us", "0", "--supervisor-timeout", "30"], cwd=REPO)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                RingReader.attach(names.ring).close()
                StatusBlock.attach(names.status).close()
                break
            except SharedMemoryError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise AssertionError(f"worker did not start (exit code {proc.poll()})") from None
                time.sleep(0.05)
        yield names, proc
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        cleanup(names.all())


def fake_record(tick: int, tension_n: float = 1.0, run_id: int = 99) -> np.ndarray:
    rec = empty_records(1)
    rec["tick"], rec["t_s"], rec["tension_meas_n"], rec["tension_ref_n"] = tick, tick * 1e-3, tension_n, 1.0
    rec["state"], rec["run_id"] = int(LineState.RUNNING), run_id
    return rec


async def open_client(st: ServerThread, role: str = "viewer", *, origin: str | None = None,
                      **kwargs: Any) -> tuple[ClientConnection, dict[str, Any]]:
    """A client authenticated by its first message; returns it with the server's hello."""
    ws = await connect(st.url, origin=Origin(origin) if origin else None, proxy=None, **kwargs)
    await ws.send(json.dumps({"token": st.tokens[role]}))
    hello = json.loads(await asyncio.wait_for(ws.recv(), 5))
    assert hello["type"] == "hello", hello
    return ws, hello


async def refused(ws: ClientConnection) -> tuple[int, str]:
    """The close code and reason of a connection the server is closing."""
    try:
        while True:
            await asyncio.wait_for(ws.recv(), 10)
    except ConnectionClosed as exc:
        if exc.rcvd is None:
            raise
        return exc.rcvd.code, exc.rcvd.reason


async def collect(ws: ClientConnection, duration_s: float) -> list[dict[str, Any]]:
    """Every message received during ``duration_s``, each with its arrival time in ``_t``."""
    out: list[dict[str, Any]] = []
    end = time.monotonic() + duration_s
    while (left := end - time.monotonic()) > 0:
        try:
            raw = await asyncio.wait_for(ws.recv(), left)
        except TimeoutError:
            break
        msg = json.loads(raw)
        msg["_t"] = time.monotonic()
        out.append(msg)
    return out


async def collect_until(ws: ClientConnection, done: Callable[[dict[str, Any]], bool],
                        deadline_s: float = 15.0) -> list[dict[str, Any]]:
    """Every message received until one satisfies ``done`` (included); AssertionError after ``deadline_s``."""
    out: list[dict[str, Any]] = []
    end = time.monotonic() + deadline_s
    while not (out and done(out[-1])):
        if (left := end - time.monotonic()) <= 0:
            raise AssertionError(f"no such message within {deadline_s} s: {len(out)} others, {out[-3:]!r}")
        try:
            msg = json.loads(await asyncio.wait_for(ws.recv(), left))
        except TimeoutError:
            continue
        msg["_t"] = time.monotonic()
        out.append(msg)
    return out


def wait_for(predicate: Any, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def frames_of(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [m for m in messages if m["type"] == "frame"]


def rate_hz(frames: list[dict[str, Any]]) -> float:
    return (len(frames) - 1) / (frames[-1]["_t"] - frames[0]["_t"])


def events_of(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [m for m in messages if m["type"] == "event"]


BURST = 1000


def publish_jobs(st: ServerThread, n: int) -> None:
    """``n`` job events on the app's bus, from another thread (as the job runner would)."""
    bus = ctx_of(st.app).events
    for i in range(n):
        bus.publish("job", {"id": 1, "progress": i / n, "n": i})


def metric_values(text: str) -> dict[str, float]:
    out = {}
    for line in text.splitlines():
        if line and not line.startswith("#"):
            name, value = line.rsplit(" ", 1)
            out[name] = float(value)
    return out
