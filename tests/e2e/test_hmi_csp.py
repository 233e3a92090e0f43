"""The HMI under its own Content-Security-Policy (docs/SECURITY.md): every screen, the live stream and
the twin's iframe load in Chromium with the CSP enforced and not one violation (Chromium reports each
as a console error, which ``PageWatch`` records). Waits are locator waits only: Playwright's string
predicates would need ``eval``, which this CSP forbids."""

from __future__ import annotations

from e2e_helpers import READY, SCREENS, PageWatch, start_run
from playwright.sync_api import Browser
from worker_helpers import ADMIN_PW, Server


def test_every_screen_runs_under_the_csp_without_a_violation(server: Server, browser: Browser) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 800})  # the CSP enforced
    page = context.new_page()
    watch = PageWatch().attach(page)
    try:
        response = page.goto(server.base + "/")
        assert response is not None
        csp = response.headers["content-security-policy"]
        assert "script-src 'self'" in csp and "unsafe" not in csp
        page.get_by_test_id("login-username").fill("admin")
        page.get_by_test_id("login-password").fill(ADMIN_PW)
        page.get_by_test_id("login-submit").click()
        page.get_by_test_id("line-state").wait_for(state="visible")
        page.locator("#conn", has_text="live").wait_for(timeout=15_000)  # the stream connected
        if server.line()["state"] == "idle":
            start_run(server, "paper-fig9")
        for screen in SCREENS:
            page.goto(f"{server.base}/#/{screen}")
            first, *others = READY[screen]
            ready = page.locator(first)
            for other in others:
                ready = ready.or_(page.locator(other))
            ready.first.wait_for(state="visible", timeout=15_000)
            page.wait_for_timeout(2000 if screen == "twin" else 500)  # live redraws, the twin's frame loading
        assert not [p for p in watch.problems if "Content Security Policy" in p], watch.problems
        twin = server.health()["twin"]["url"].rstrip("/").rsplit(":", 1)[1]
        # leaving the twin's screen removes viser's iframe while its own worker script may still load
        watch.problems = [p for p in watch.problems if not (p.endswith("net::ERR_ABORTED") and f":{twin}/" in p)]
        watch.assert_clean()
    finally:
        context.close()
