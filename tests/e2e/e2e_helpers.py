"""Helpers for the HMI browser tests: Debian's Chromium under Playwright, a watch on everything the
page reports (console errors, uncaught exceptions, failed requests, HTTP errors), log-in, and line
set-up through the public API (a unique module name: ``conftest`` is taken several times)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from playwright.sync_api import ConsoleMessage, Page, Request, Response
from worker_helpers import REPO, Server, wait_for

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SHOTS = REPO / "build" / "e2e-screenshots"
VIEWPORTS = ((1280, 800), (1920, 1080))
SCREENS = ("overview", "alarms", "recipes", "recipes/paper-fig9", "runs", "runs/1", "models", "twin", "diagnostics",
           "admin")
USER_PW = "e2e-user-password"
BYPASS_CSP = True
"""Playwright evaluates ``wait_for_function`` predicates with ``eval`` in the page, which the HMI's CSP
(``script-src 'self'``) forbids, so the behaviour tests bypass it; ``test_hmi_csp.py`` runs every screen
under the CSP itself and fails on any violation."""


@dataclass
class Expected:
    status: int
    path: str
    seen: int = 0


@dataclass
class PageWatch:
    """Everything that went wrong on a page. ``expect(status, path)`` declares one failure a test
    provokes on purpose (e.g. the 422 of a bad recipe); every other one fails ``assert_clean``."""

    problems: list[str] = field(default_factory=list)
    expected: list[Expected] = field(default_factory=list)

    def attach(self, page: Page) -> PageWatch:
        page.on("console", self._console)
        page.on("pageerror", lambda exc: self.problems.append(f"uncaught exception: {exc}"))
        page.on("requestfailed", self._failed)
        page.on("response", self._response)
        return self

    def expect(self, status: int, path: str) -> Expected:
        e = Expected(status, path)
        self.expected.append(e)
        return e

    def _is_expected(self, status: int, url: str, count: bool) -> bool:
        for e in self.expected:
            if e.status == status and url.split("?")[0].endswith(e.path):
                if count:
                    e.seen += 1
                return True
        return False

    def _console(self, msg: ConsoleMessage) -> None:
        if msg.type != "error":
            return
        m = re.search(r"status of (\d{3})", msg.text)
        if m and self._is_expected(int(m.group(1)), msg.location.get("url", ""), count=False):
            return
        self.problems.append(f"console error: {msg.text} at {msg.location}")

    def _failed(self, request: Request) -> None:
        failure = request.failure or ""
        if "ERR_ABORTED" in failure and request.resource_type in ("websocket", "fetch", "document"):
            return  # navigating away cancels what the previous screen was loading: not a failure
        self.problems.append(f"request failed: {request.method} {request.url}: {failure}")

    def _response(self, response: Response) -> None:
        if response.status >= 400 and not self._is_expected(response.status, response.url, count=True):
            self.problems.append(f"HTTP {response.status}: {response.request.method} {response.url}")

    def assert_clean(self) -> None:
        assert not self.problems, "the page reported problems:\n" + "\n".join(self.problems)


def login(page: Page, base: str, username: str, password: str) -> None:
    page.goto(base + "/")
    page.get_by_test_id("login-username").fill(username)
    page.get_by_test_id("login-password").fill(password)
    page.get_by_test_id("login-submit").click()
    page.get_by_test_id("line-state").wait_for(state="visible")
    page.wait_for_function("document.getElementById('conn').textContent === 'live'", timeout=15_000)


def create_user(server: Server, username: str, role: str) -> None:
    r = server.post("/api/v1/users", {"username": username, "password": USER_PW, "role": role})
    assert r.status_code in (201, 409), r.text


def ack_all(server: Server) -> None:
    for alarm in server.get("/api/v1/alarms").json():
        if not alarm["acknowledged"]:
            r = server.post(f"/api/v1/alarms/{alarm['id']}/ack", {"comment": "e2e set-up"})
            assert r.status_code in (200, 409), r.text


def ensure_idle(server: Server, deadline_s: float = 30.0) -> None:
    """The line idle with no unacknowledged alarm, whatever the previous test left."""
    state = server.line()["state"]
    if state in ("starting", "running"):
        server.post("/api/v1/line/stop")
    elif state in ("tripped", "estopped"):
        ack_all(server)
        r = server.post("/api/v1/line/reset")
        assert r.status_code == 202, r.text
    server.wait_line("idle", deadline_s)
    ack_all(server)


def start_run(server: Server, recipe: str) -> int:
    r = server.post("/api/v1/line/start", {"recipe": recipe})
    assert r.status_code == 202, r.text
    run_id: int = r.json()["run_id"]
    server.wait_line("running", 20)
    return run_id


def has_route(server: Server, method: str, path: str) -> bool:
    doc: dict[str, Any] = server.client.get("/api/v1/openapi.json").json()
    return method.lower() in doc["paths"].get(path, {})


def shoot(page: Page, name: str) -> Path:
    SHOTS.mkdir(parents=True, exist_ok=True)
    size = page.viewport_size or {"width": 0, "height": 0}
    path = SHOTS / f"{name.replace('/', '-')}-{size['width']}x{size['height']}.png"
    page.screenshot(path=str(path))
    return path


READY: dict[str, tuple[str, ...]] = {
    "overview": ("[data-testid=tension-chart] canvas",),
    "alarms": ("[data-testid=alarms-table]", "[data-testid=alarms-empty]"),
    "recipes": ("[data-testid=recipes-table]",), "recipes/paper-fig9": ("[data-testid=recipe-versions]",),
    "runs": ("[data-testid=runs-table]", "[data-testid=runs-empty]"),
    "runs/1": ("[data-testid=run-residual-residual_omega_r_rad_s] canvas",),
    "models": ("#screen[data-loaded=true] h2",),
    "twin": ("[data-testid=twin-frame]", "[data-testid=twin-off]"), "diagnostics": ("[data-testid=diag-service]",),
    "admin": ("[data-testid=users-table]",),
}
"""What each screen shows once it has loaded (any one of the selectors)."""
LIVE = frozenset({"overview", "diagnostics"})
"""Screens with live trends (redrawn from the stream)."""


def open_screen(page: Page, base: str, screen: str) -> None:
    """Go to ``screen`` and wait until it has loaded what it shows (and its live trends redrew)."""
    page.goto(f"{base}/#/{screen}")
    first, *others = READY[screen]
    ready = page.locator(first)
    for other in others:
        ready = ready.or_(page.locator(other))
    ready.first.wait_for(state="visible", timeout=15_000)
    if screen in LIVE:
        draws = page.evaluate("window.r2rHmi.stats.liveDraws")
        page.wait_for_function(f"window.r2rHmi.stats.liveDraws >= {draws + 4}", timeout=10_000)


__all__ = ["BYPASS_CSP", "CHROMIUM", "CHROMIUM_ARGS", "READY", "SCREENS", "SHOTS", "USER_PW", "VIEWPORTS",
           "PageWatch", "ack_all", "create_user", "ensure_idle", "has_route", "login", "open_screen", "shoot",
           "start_run", "wait_for"]
