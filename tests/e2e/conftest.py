"""Fixtures for the HMI browser tests (tests/e2e): a real ``r2r serve`` per module (real worker, real
SQLite file), Debian's Chromium driven by Playwright, one watched page per test."""

from __future__ import annotations

import socket
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1] / "service"))

from e2e_helpers import BYPASS_CSP, CHROMIUM, CHROMIUM_ARGS, PageWatch
from playwright.sync_api import Browser, Page, sync_playwright
from worker_helpers import Server


@pytest.fixture(scope="module")
def twin_blocker() -> Iterator[int]:
    """A port held open, asked of the twin: viser must move to another one and health must say which."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, twin_blocker: int) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("e2e") / "data", env={"R2R_TWIN_PORT": str(twin_blocker)})
    try:
        s.wait_ready()
        yield s
    finally:
        s.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    if not CHROMIUM.exists():
        pytest.fail(f"{CHROMIUM} is missing: `make chromium` (or `apt-get install chromium`) installs it")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def watched(browser: Browser) -> Iterator[tuple[Page, PageWatch]]:
    """A fresh browser context (no cookies) at the panel size, 1280×800, with its problems recorded."""
    context = browser.new_context(viewport={"width": 1280, "height": 800}, bypass_csp=BYPASS_CSP)
    page = context.new_page()
    watch = PageWatch().attach(page)
    try:
        yield page, watch
    finally:
        context.close()
