"""Fixtures for the HMI browser tests (tests/e2e): one real ``r2r serve`` (real worker, real SQLite file)
shared by every module that needs no settings of its own — each test leaves the line idle —, Debian's
Chromium driven by Playwright, one watched page per test with the HMI's Content-Security-Policy
enforced (any violation is a console error the watch records).

The browser and the shared service are *package*-scoped (this folder is a package): they end when a
pytest-xdist worker leaves tests/e2e for another folder. Playwright's sync API keeps its event loop
marked as running in the main thread while it is open, and an ``asyncio.run`` there (every anyio test)
would fail."""

from __future__ import annotations

import json
import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from e2e_helpers import CHROMIUM, CHROMIUM_ARGS, DEADMAN_S, PageWatch
from playwright.sync_api import Browser, Page, sync_playwright
from worker_helpers import Server


@pytest.fixture(scope="package")
def twin_blocker() -> Iterator[int]:
    """A port held open, asked of the twin: viser must move to another one and health must say which."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.fixture(scope="package")
def browser() -> Iterator[Browser]:
    """Started before the service: Chromium's start-up burst on two shared cores must not starve the
    service's heartbeat thread while a run is on (docs/BENCHMARKS.md)."""
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: `make chromium` (or `apt-get install chromium`) installs it")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="package")
def server(tmp_path_factory: pytest.TempPathFactory, twin_blocker: int, browser: Browser) -> Iterator[Server]:
    env = {"R2R_TWIN_PORT": str(twin_blocker), "R2R_WINDER": json.dumps({"deadman_timeout_s": DEADMAN_S})}
    s = Server(tmp_path_factory.mktemp("e2e") / "data", env=env)
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


@pytest.fixture
def watched(browser: Browser) -> Iterator[tuple[Page, PageWatch]]:
    """A fresh browser context (no cookies) at the panel size, 1280×800, with its problems recorded."""
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    watch = PageWatch().attach(page)
    try:
        yield page, watch
    finally:
        context.close()
