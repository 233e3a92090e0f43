"""Every screen in Chromium at the panel (1280×800) and desk (1920×1080) sizes, screenshots written to
build/e2e-screenshots/; the live overview's performance while streaming (long tasks, chart updates
per second); the 3D twin's iframe loading viser's scene from the port viser really bound; a
training job's progress bar reaching 100 %. No console error or failed request on any screen."""

from __future__ import annotations

import itertools
import json
import os
import statistics
from pathlib import Path

import pytest
from e2e_helpers import (
    BYPASS_CSP,
    SCREENS,
    SHOTS,
    VIEWPORTS,
    PageWatch,
    ensure_idle,
    has_route,
    login,
    open_screen,
    shoot,
    start_run,
)
from playwright.sync_api import Browser, CDPSession, Page, expect
from worker_helpers import ADMIN_PW, Server, wait_for

pytestmark = pytest.mark.e2e
MEASURE_S = 30
LONG_TASK_LIMIT_MS = 200.0
MIN_UPDATES_PER_S = 20.0
PERF_FILE = SHOTS.parent / "e2e-perf.json"


@pytest.fixture(scope="module")
def live_run(server: Server, browser: Browser) -> int:
    """A run of paper-fig9 (55 s) started once for the module: the screens show a live line. Chromium
    is started first: its start-up burst on two shared cores can starve the service's heartbeat
    thread long enough for the worker to trip the line (supervisor_lost; docs/BENCHMARKS.md)."""
    ensure_idle(server)
    return start_run(server, "paper-fig9")

# In the page: every long task, and once a second the tension chart's redraw and frame counters.
MEASURE_JS = """(seconds) => {
  const m = window.__perf = {longtasks: [], samples: [], done: false};
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) m.longtasks.push({start_ms: e.startTime, duration_ms: e.duration});
  }).observe({type: "longtask"});
  const st = window.r2rHmi.stats;
  const sample = () => m.samples.push({t_ms: performance.now(), draws: st.byTitle["Tension [N]"] || 0,
                                       frames: window.r2rHmi.stream.framesReceived, live_draws: st.liveDraws,
                                       live_draw_ms: st.liveDrawMs});
  sample();
  const timer = setInterval(() => {
    sample();
    if (m.samples.length > seconds) { clearInterval(timer); m.done = true; }
  }, 1000);
}"""


def main_thread_metrics(cdp: CDPSession) -> dict[str, float]:
    """Chromium's cumulative main-thread counters [s]: ``ThreadTime`` (CPU time) and ``TaskDuration``
    (wall time inside tasks). Their difference is time the thread was runnable but not running."""
    metrics = {m["name"]: m["value"] for m in cdp.send("Performance.getMetrics")["metrics"]}
    return {"ThreadTime": metrics.get("ThreadTime", float("nan")), "TaskDuration": metrics["TaskDuration"]}


def rates(samples: list[dict[str, float]], key: str) -> list[float]:
    """Per-interval rates [1/s] of a counter sampled about once a second."""
    return [(b[key] - a[key]) / ((b["t_ms"] - a["t_ms"]) / 1000.0) for a, b in itertools.pairwise(samples)]


def test_streaming_overview_has_no_long_task_over_200_ms_and_20_chart_updates_per_s(
        server: Server, live_run: int, watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    login(page, server.base, "admin", ADMIN_PW)
    open_screen(page, server.base, "overview")
    cdp = page.context.new_cdp_session(page)
    cdp.send("Performance.enable")
    before = main_thread_metrics(cdp)
    page.evaluate(MEASURE_JS, MEASURE_S)
    page.wait_for_function("window.__perf.done", timeout=(MEASURE_S + 15) * 1000, polling=500)
    after = main_thread_metrics(cdp)
    perf = page.evaluate("window.__perf")
    shoot(page, "overview-live")  # 30 s of a live run in the trends
    # The page's work is the same whether the run goes on or the line trips (the worker streams its
    # records either way); a trip is recorded with the result, since on this shared machine the worker
    # may trip the line with supervisor_lost when the service is starved of CPU (docs/BENCHMARKS.md).
    line = server.line()
    draws = rates(perf["samples"], "draws")
    frames = rates(perf["samples"], "frames")
    span_s = (perf["samples"][-1]["t_ms"] - perf["samples"][0]["t_ms"]) / 1000.0
    longest = max((t["duration_ms"] for t in perf["longtasks"]), default=0.0)
    first, end = perf["samples"][0], perf["samples"][-1]
    result = {
        "measured_s": round(span_s, 2), "long_tasks": len(perf["longtasks"]), "longest_task_ms": round(longest, 1),
        "chart_updates_per_s_mean": round(statistics.fmean(draws), 2), "chart_updates_per_s_min": round(min(draws), 2),
        "frames_per_s_mean": round(statistics.fmean(frames), 2), "frames_per_s_min": round(min(frames), 2),
        "redraw_ms_mean": round((end["live_draw_ms"] - first["live_draw_ms"])
                                / max(1, end["live_draws"] - first["live_draws"]), 2),
        "redraw_ms_max": round(page.evaluate("window.r2rHmi.stats.liveDrawMaxMs"), 1),
        "load_avg_1min": round(os.getloadavg()[0], 2), "line_state_after": line["state"],
        "trip": (line["trip"] or {}).get("kind"),
        # the renderer's main thread over the window: CPU time it used vs wall time its tasks took
        "main_thread_cpu_pct": round(100 * (after["ThreadTime"] - before["ThreadTime"]) / span_s, 1),
        "main_thread_busy_pct": round(100 * (after["TaskDuration"] - before["TaskDuration"]) / span_s, 1)}
    PERF_FILE.parent.mkdir(parents=True, exist_ok=True)
    PERF_FILE.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nHMI streaming performance over {span_s:.1f} s: {result}")
    assert span_s >= MEASURE_S
    assert min(frames) > 0, f"the stream stopped during the measurement: {result}"
    assert longest <= LONG_TASK_LIMIT_MS, f"a long task of {longest:.0f} ms (> {LONG_TASK_LIMIT_MS:.0f} ms): {result}"
    assert min(draws) >= MIN_UPDATES_PER_S, f"the tension chart fell below {MIN_UPDATES_PER_S}/s in a second: {result}"
    watch.assert_clean()


@pytest.mark.parametrize("viewport", VIEWPORTS, ids=[f"{w}x{h}" for w, h in VIEWPORTS])
def test_every_screen_loads_clean_and_is_captured(server: Server, live_run: int, browser: Browser,
                                                 viewport: tuple[int, int]) -> None:
    context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]}, bypass_csp=BYPASS_CSP)
    page = context.new_page()
    watch = PageWatch().attach(page)
    try:
        login(page, server.base, "admin", ADMIN_PW)
        written: list[Path] = []
        for screen in SCREENS:
            open_screen(page, server.base, screen)
            if screen == "overview":  # a trend worth looking at: 10 s of the live run
                page.wait_for_function("window.r2rHmi.store.history.length >= 250", timeout=30_000)
            if screen == "twin":
                expect(page.frame_locator("[data-testid=twin-frame]").locator("canvas").first).to_be_visible(
                    timeout=20_000)
            written.append(shoot(page, screen))
        assert all(p.stat().st_size > 10_000 for p in written), written
        watch.assert_clean()
    finally:
        context.close()


def test_twin_frame_loads_the_viser_scene_from_its_real_port(server: Server, twin_blocker: int,
                                                             watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    twin = server.health()["twin"]
    assert twin["enabled"] and twin["running"], twin
    assert twin["port"] != twin_blocker, "viser was asked for a taken port: it must have moved on"
    assert twin["url"] == f"http://127.0.0.1:{twin['port']}/"
    updates = twin["updates"]
    login(page, server.base, "admin", ADMIN_PW)
    open_screen(page, server.base, "twin")
    frame = page.get_by_test_id("twin-frame")
    assert frame.get_attribute("src") == twin["url"]
    expect(page.frame_locator("[data-testid=twin-frame]").locator("canvas").first).to_be_visible(timeout=20_000)
    # viser counts a client once its scene has loaded and it reported its camera
    live = wait_for("the iframe's viser client connected",
                    lambda: (t := server.health()["twin"])["clients"] >= 1 and t, 20)
    assert live["updates"] > updates, "the scene is not being updated from the stream"
    watch.assert_clean()


def test_twin_off_is_said_clearly(tmp_path: Path, browser: Browser) -> None:
    off = Server(tmp_path / "data", env={"R2R_TWIN_ENABLED": "false"})
    context = browser.new_context(viewport={"width": 1280, "height": 800}, bypass_csp=BYPASS_CSP)
    try:
        off.wait_ready()
        twin = off.health()["twin"]
        assert twin["enabled"] is False and twin["running"] is False and twin["url"] is None
        page = context.new_page()
        watch = PageWatch().attach(page)
        login(page, off.base, "admin", ADMIN_PW)
        open_screen(page, off.base, "twin")
        expect(page.get_by_test_id("twin-off")).to_contain_text("The 3D twin is off")
        expect(page.get_by_test_id("twin-off")).to_contain_text("R2R_TWIN_ENABLED")
        expect(page.get_by_test_id("twin-frame")).to_have_count(0)
        watch.assert_clean()
    finally:
        context.close()
        off.stop()


def test_training_job_progress_bar_reaches_100_percent(server: Server, live_run: int,
                                                       watched: tuple[Page, PageWatch]) -> None:
    if not has_route(server, "post", "/api/v1/jobs"):
        pytest.skip("POST /api/v1/jobs (training jobs, issue 12) is not in this service yet")
    page, watch = watched
    run_id = live_run
    server.wait_run(run_id, "completed", 90)
    login(page, server.base, "admin", ADMIN_PW)
    open_screen(page, server.base, "models")
    page.get_by_test_id(f"train-run-{run_id}").check()
    page.get_by_test_id("train-effort").select_option("quick")  # the small exact-fit subset: a test-sized job
    # one run is one session; training holds one out, so two simulated healthy sessions join it
    page.get_by_test_id("train-synthetic-sessions").fill("2")
    page.get_by_test_id("train-synthetic-seconds").fill("10")
    page.get_by_test_id("train-start").click()
    progress = page.get_by_test_id("job-progress")
    expect(progress).to_have_attribute("value", "100", timeout=300_000)
    expect(page.get_by_test_id("job-progress-text")).to_contain_text("succeeded")
    expect(page.get_by_test_id("models-table")).to_be_visible()
    watch.assert_clean()
