"""The operator's flow in a real Chromium against a real ``r2r serve``: log in, start paper-fig9, the
tension trend moves, a yarn break injected through the API is named by the banner within 1 s,
acknowledge, reset, the trip in the run's plot; a recipe edit with a bad value shows the API's
message at that field; a viewer sees no command button. No console error or failed request anywhere.
Then the HMI's pure functions, run in Chromium as the page loads them (ES modules from the server)."""

from __future__ import annotations

import csv
import io
import re
import time
from pathlib import Path
from typing import Any

import pytest
from e2e_helpers import USER_PW, PageWatch, create_user, ensure_idle, login, open_screen, shoot
from playwright.sync_api import Page, expect
from worker_helpers import ADMIN_PW, Server, wait_for

pytestmark = pytest.mark.e2e
BANNER_DEADLINE_S = 1.0
FOCUS_JS = """(() => { const s = getComputedStyle(document.activeElement);
  return [document.activeElement.tagName, s.outlineStyle, parseFloat(s.outlineWidth)]; })()"""


def test_operator_runs_paper_fig9_and_handles_a_yarn_break(server: Server, watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    ensure_idle(server)
    login(page, server.base, "admin", ADMIN_PW)

    # start paper-fig9 from the overview (recipe choice + confirmation)
    page.get_by_test_id("recipe-select").select_option("paper-fig9")
    page.get_by_test_id("start-button").click()
    page.get_by_test_id("confirm-ok").click()
    expect(page.get_by_test_id("line-state")).to_contain_text("running", timeout=20_000)
    run_id = server.line()["run_id"]
    assert isinstance(run_id, int)

    # the tension chart visibly updates: its pixels change and it gains points
    chart = page.get_by_test_id("tension-chart")
    page.wait_for_function("window.r2rHmi.stats.byTitle['Tension [N]'] > 10", timeout=10_000)
    before = chart.screenshot()
    draws = page.evaluate("window.r2rHmi.stats.byTitle['Tension [N]']")
    page.wait_for_function(f"window.r2rHmi.stats.byTitle['Tension [N]'] >= {draws + 10}", timeout=5_000)
    assert chart.screenshot() != before, "the tension chart did not change over 10 redraws"

    # inject a yarn break through the API; the banner names it within 1 s
    banner = page.get_by_test_id("alarm-banner")
    expect(banner).to_contain_text("No unacknowledged alarms")
    t0 = time.monotonic()
    r = server.post("/api/v1/line/faults", {"kind": "yarn_break"})
    assert r.status_code == 202, r.text
    expect(banner).to_contain_text("yarn_break", timeout=10_000)  # then check how long it took
    banner_s = time.monotonic() - t0
    assert banner_s <= BANNER_DEADLINE_S, f"the banner named the yarn break after {banner_s:.2f} s"
    (alarm,) = [a for a in server.get("/api/v1/alarms").json() if a["kind"] == "yarn_break"]
    expect(banner).to_contain_text(alarm["message"])
    print(f"\nbanner named the yarn break {banner_s * 1000:.0f} ms after the fault was injected")
    expect(page.get_by_test_id("line-state")).to_contain_text("tripped · yarn_break", timeout=5_000)
    expect(page.get_by_test_id("schematic-trip")).to_contain_text("yarn break", timeout=5_000)
    shoot(page, "overview-tripped")

    # acknowledge from the banner, then reset
    page.get_by_test_id("ack-button").click()
    expect(banner).to_contain_text("No unacknowledged alarms", timeout=5_000)
    assert all(a["acknowledged"] for a in server.get("/api/v1/alarms").json())
    reset = page.get_by_test_id("reset-button")
    expect(reset).to_be_enabled()
    reset.click()
    expect(page.get_by_test_id("line-state")).to_contain_text("idle", timeout=20_000)

    # the alarm history, exported as CSV, has the yarn break with who acknowledged it
    page.get_by_test_id("nav-alarms").click()
    page.get_by_test_id("alarms-tab-history").click()
    expect(page.get_by_test_id("alarms-table")).to_contain_text(alarm["message"])
    with page.expect_download() as download:
        page.get_by_test_id("alarms-csv").click()
    rows = list(csv.DictReader(io.StringIO(Path(download.value.path()).read_text())))
    (row,) = [x for x in rows if x["id"] == str(alarm["id"])]
    assert (row["kind"], row["acked_by"], row["message"]) == ("yarn_break", "admin", alarm["message"])
    shoot(page, "alarms-history")

    # open the run: the trip is marked in its plots, at the recorded trip time
    run = server.wait_run(run_id, "tripped", 30)
    page.get_by_test_id("nav-runs").click()
    page.get_by_test_id(f"run-open-{run_id}").click()
    marker = page.get_by_test_id("run-trip-marker")
    expect(marker).to_contain_text("yarn_break", timeout=15_000)
    assert run["trip_cause"] == "yarn_break"
    tel = server.get(f"/api/v1/runs/{run_id}/telemetry", params={"columns": "state", "max_points": 20000}).json()
    trip_s = next(t for t, s in zip(tel["t_s"], tel["state"], strict=True) if s == 4)
    shown_s = float(marker.inner_text().split("Trip at ")[1].split(" s")[0])
    assert abs(shown_s - trip_s) < 0.05, (shown_s, trip_s)  # 20000 points of a ~25 s run: ≤ 3 ms apart
    expect(page.get_by_test_id("run-tension-plot").locator("canvas").first).to_be_visible()
    expect(page.get_by_test_id("run-evidence")).to_contain_text("Yarn break")
    expect(page.get_by_test_id("run-residual-residual_omega_r_rad_s").locator("canvas").first).to_be_visible()
    shoot(page, "run-tripped")
    watch.assert_clean()


def test_recipe_edit_with_a_bad_value_shows_the_error_at_that_field(server: Server,
                                                                   watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    login(page, server.base, "admin", ADMIN_PW)
    open_screen(page, server.base, "recipes/paper-fig9")
    name = f"e2e-fig9-{int(time.time())}"
    page.get_by_test_id("clone-name").fill(name)
    page.get_by_test_id("clone-button").click()
    expect(page.get_by_test_id("recipe-title")).to_have_text(f"{name} v1", timeout=10_000)

    watch.expect(422, f"/api/v1/recipes/{name}")
    tension = page.get_by_test_id("recipe-field-profile[0].tension_n")
    tension.fill("60")
    page.get_by_test_id("recipe-save").click()
    error = page.locator('.field-error[data-error-for="profile[0].tension_n"]')
    expect(error).to_be_visible(timeout=10_000)
    expect(error).to_contain_text("profile[0].tension_n = 60:")
    expect(error).to_contain_text("less than or equal to 50")
    expect(tension).to_have_attribute("aria-invalid", "true")
    assert watch.expected[0].seen == 1
    assert server.get(f"/api/v1/recipes/{name}/versions").json()[0]["version"] == 1  # nothing stored

    # a good value is saved as version 2, and the diff shows the change
    tension.fill("0.3")
    page.get_by_test_id("recipe-save").click()
    expect(page.get_by_test_id("recipe-title")).to_have_text(f"{name} v2", timeout=10_000)
    page.get_by_test_id("diff-button").click()
    expect(page.get_by_test_id("recipe-diff").locator(".chg").first).to_be_visible()
    watch.assert_clean()


def test_viewer_sees_no_command_buttons(server: Server, watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    ensure_idle(server)
    create_user(server, "viewer1", "viewer")
    r = server.post("/api/v1/line/estop")  # an unacknowledged alarm, so the banner has one to show
    assert r.status_code == 202, r.text
    wait_for("estop alarm", lambda: [a for a in server.get("/api/v1/alarms").json() if not a["acknowledged"]], 10)
    try:
        login(page, server.base, "viewer1", USER_PW)
        expect(page.get_by_test_id("alarm-banner")).not_to_contain_text("No unacknowledged alarms", timeout=5_000)
        expect(page.get_by_test_id("estop-button")).to_be_visible()  # a viewer may e-stop (docs/API.md)
        expect(page.get_by_test_id("nav-admin")).to_have_count(0)
        # keyboard: Tab moves through the controls and the focused one is drawn with a visible outline
        for _ in range(3):
            page.keyboard.press("Tab")
            outline = page.evaluate(FOCUS_JS)
            assert outline[0] != "BODY" and outline[1] != "none" and outline[2] >= 2, outline
        commands = ["start-button", "stop-button", "reset-button", "ack-button", "recipe-select", "setpoint-apply",
                    "recipe-save", "clone-button", "train-start", "sysid-start", "new-user-create"]
        for screen in ("overview", "alarms", "recipes", "recipes/paper-fig9", "runs", "models", "diagnostics"):
            open_screen(page, server.base, screen)
            expect(page.get_by_test_id("estop-button")).to_be_visible()  # on every screen
            for testid in commands:
                expect(page.get_by_test_id(testid)).to_have_count(0)
            actions = page.locator("#screen button.small").filter(
                has_text=re.compile("Acknowledge|Shelve|Activate|Cancel"))
            expect(actions).to_have_count(0)
        watch.assert_clean()
    finally:
        ensure_idle(server)


# -- the HMI's pure functions, in the browser -----------------------------------------------------

def run_module(page: Page, base: str, module: str, body: str) -> Any:
    page.goto(base + "/favicon.svg")  # same origin, no app code running
    return page.evaluate(f"(async () => {{ const m = await import('/js/{module}'); {body} }})()")


@pytest.fixture
def page(watched: tuple[Page, PageWatch]) -> Page:
    return watched[0]


def test_schematic_yarn_touches_both_rolls(server: Server, page: Page) -> None:
    out = run_module(page, server.base, "schematic.js", """
        const c1 = {x: 95, y: 150}, c2 = {x: 220, y: 48};
        const [p1, p2] = m.upperTangent(c1, 30, c2, 9);
        const dot = (p, c) => (p.x - c.x) * (p2.x - p1.x) + (p.y - c.y) * (p2.y - p1.y);
        return [Math.hypot(p1.x - c1.x, p1.y - c1.y), Math.hypot(p2.x - c2.x, p2.y - c2.y), dot(p1, c1), dot(p2, c2),
                p1.y < c1.y];""")
    assert out[0] == pytest.approx(30) and out[1] == pytest.approx(9)
    assert out[2] == pytest.approx(0, abs=1e-9) and out[3] == pytest.approx(0, abs=1e-9) and out[4] is True


def test_segment_of_a_run_time(server: Server, page: Page) -> None:
    out = run_module(page, server.base, "header.js", """
        const r = {profile: [{duration_s: 5}, {duration_s: 5}, {duration_s: 10}]};
        const at = [0, 4.99, 5, 12, 19.9, 25].map((t) => m.segmentAt(r, t));
        return at.concat([m.segmentAt(null, 3), m.segmentAt(r, null)]);""")
    assert out == [0, 0, 1, 2, 2, 2, None, None]


def test_csv_quotes_what_needs_quoting(server: Server, page: Page) -> None:
    out = run_module(page, server.base, "dom.js",
                     "return m.toCsv(['a', 'b'], [['x,y', 'say \"hi\"'], [null, {k: 1}], ['line\\nbreak', 3]]);")
    assert out == 'a,b\r\n"x,y","say ""hi"""\r\n,"{""k"":1}"\r\n"line\nbreak",3\r\n'


def test_monitor_band_is_prediction_plus_minus_threshold(server: Server, page: Page) -> None:
    out = run_module(page, server.base, "screens/overview.js", """
        const f = {signals: {tension_meas_n: {last: 1.10}, residual_tension_n: {last: 0.05},
                             threshold_tension_n: {last: 0.2}}};
        const unarmed = {signals: {tension_meas_n: {last: 1.1}, residual_tension_n: {last: 0.0},
                                   threshold_tension_n: {last: null}}};
        return [m.band(f, 1), m.band(f, -1), m.band(unarmed, 1)];""")
    assert out[0] == pytest.approx(1.25) and out[1] == pytest.approx(0.85) and out[2] is None


def test_tick_labels_carry_the_decimals_the_spacing_needs(server: Server, page: Page) -> None:
    out = run_module(page, server.base, "charts.js",
                     "return [m.tickValues(null, [0, 0.25, 0.5]), m.tickValues(null, [-10, 0, 10]), "
                     "m.tickValues(null, [0.001, 0.002])];")
    assert out == [["0.00", "0.25", "0.50"], ["-10", "0", "10"], ["0.001", "0.002"]]


def test_metrics_text_and_trip_time(server: Server, page: Page) -> None:
    metrics = run_module(page, server.base, "screens/diagnostics.js",
                         "return m.parseMetrics('# HELP x\\nr2r_stream_clients 2\\nr2r_x{a=\"b c\"} 1.5\\n');")
    assert metrics == {"r2r_stream_clients": 2, 'r2r_x{a="b c"}': 1.5}
    trip = run_module(page, server.base, "screens/runs.js",
                      "return [m.tripTime({t_s: [0, 0.1, 0.2, 0.3], state: [2, 2, 4, 4]}), "
                      "m.tripTime({t_s: [0, 1], state: [2, 3]})];")
    assert trip == [0.2, None]
