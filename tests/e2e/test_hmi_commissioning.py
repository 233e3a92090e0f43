"""The Commissioning screen in a real Chromium against ``r2r serve --plant quanser`` on the virtual rig (its
unwinder encoder mounted the other way round, its load-cell amplifier 2 % high): the live I/O view, the
encoder direction test catching the wrong sign, a calibration with the bench's known weight adopted and read
back, an output forced only after the confirmation and only while the button is held; and the screen under
the HMI's CSP without a violation."""

from __future__ import annotations

import json
from collections.abc import Iterator

import pytest
from e2e_helpers import PageWatch, login
from playwright.sync_api import Browser, Page, expect
from worker_helpers import ADMIN_PW, Server, adopt_card_settings, wait_for

pytestmark = pytest.mark.e2e


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("e2e-commission") / "data", plant="quanser",
               env={"R2R_QUANSER_SDK": "virtual", "R2R_TWIN_ENABLED": "false",
                    "R2R_VIRTUAL_RIG": json.dumps({"encoder_sign_u": -1, "amp_span_error": 0.02})})
    try:
        s.wait_ready(120)
        adopt_card_settings(s)
        wait_for("the worker 2 s old", lambda: (s.health()["worker"]["tick"] or 0) > 2000, 60, 0.2)
        yield s
    finally:
        s.stop()


def open_commissioning(page: Page, server: Server) -> None:
    page.get_by_test_id("nav-commissioning").click()
    page.get_by_test_id("io-table").wait_for(state="visible", timeout=15_000)
    page.get_by_test_id("checklist-table").wait_for(state="visible", timeout=15_000)


def test_the_direction_test_and_a_calibration_on_the_virtual_rig(server: Server,
                                                                  watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    login(page, server.base, "admin", ADMIN_PW)
    open_commissioning(page, server)
    expect(page.get_by_test_id("io-estop_input")).to_have_attribute("data-state", "closed")
    expect(page.get_by_test_id("checklist-start")).to_contain_text("A start is refused until verified")

    # the direction test catches the unwinder's wrong sign, and names the fix
    tests = page.get_by_test_id("comm-tests-form")
    tests.locator("select[name=axis]").select_option("unwinder")
    page.get_by_test_id("test-encoder-direction").click()
    result = page.get_by_test_id("test-result")
    expect(result).to_have_attribute("data-passed", "false", timeout=30_000)
    expect(result).to_contain_text("the encoder sign is wrong")
    expect(page.get_by_test_id("test-fix")).to_contain_text('{"encoder_sign_u":-1}')
    tests.locator("select[name=axis]").select_option("rewinder")
    page.get_by_test_id("test-encoder-direction").click()
    expect(result).to_contain_text("rewinder", timeout=30_000)
    expect(result).to_have_attribute("data-passed", "true")
    expect(page.get_by_test_id("check-encoder_direction.unwinder")).to_have_attribute("data-state", "failed")
    expect(page.get_by_test_id("check-encoder_direction.rewinder")).to_have_attribute("data-state", "verified")

    # the calibration wizard: zero, a known 10 N on the roller (the virtual rig's bench), adopt, read 5 N back
    cal = page.get_by_test_id("calibration-form")

    def hang(load_n: str) -> None:
        cal.locator("input[name=weight_n]").fill(load_n)
        page.get_by_test_id("bench-weight").click()
        expect(page.get_by_test_id("calibration-status")).to_contain_text("guide roller", timeout=10_000)

    hang("0")
    page.get_by_test_id("cal-zero").click()
    expect(page.get_by_test_id("cal-zero-result")).to_contain_text("zero:", timeout=30_000)
    hang("10")
    cal.locator("input[name=known_load_n]").fill("10")
    page.get_by_test_id("cal-span").click()
    expect(page.get_by_test_id("cal-span-result")).to_have_attribute("data-passed", "true", timeout=30_000)
    page.get_by_test_id("cal-adopt").click()
    page.get_by_test_id("confirm-ok").click()
    expect(page.get_by_test_id("cal-adopted")).to_contain_text("Calibration version 1 adopted: load-cell calibration "
                                                               "in use", timeout=15_000)
    hang("5")
    cal.locator("input[name=readback_load_n]").fill("5")
    page.get_by_test_id("cal-check").click()
    expect(page.get_by_test_id("cal-check-result")).to_have_attribute("data-passed", "true", timeout=30_000)
    expect(page.get_by_test_id("check-loadcell_calibration")).to_have_attribute("data-state", "verified")
    hang("0")
    (adopted,) = server.get("/api/v1/calibrations").json()
    assert abs(adopted["gain_n_per_v"] / (5.0 / 1.02) - 1.0) < 0.002
    watch.assert_clean()


def test_an_output_is_forced_only_after_the_confirmation_and_while_held(server: Server,
                                                                        watched: tuple[Page, PageWatch]) -> None:
    page, watch = watched
    login(page, server.base, "admin", ADMIN_PW)
    open_commissioning(page, server)
    lamp = page.get_by_test_id("io-alarm_lamp")
    expect(lamp).to_have_attribute("data-state", "off")
    page.get_by_test_id("force-panel").locator("select[name=output]").select_option("alarm_lamp")
    page.get_by_test_id("force-arm").click()
    page.locator("#confirm-cancel").click()
    expect(page.get_by_test_id("force-hold")).to_be_hidden()  # no confirmation, no force
    page.get_by_test_id("force-arm").click()
    page.get_by_test_id("confirm-ok").click()
    hold = page.get_by_test_id("force-hold")
    hold.hover()
    page.mouse.down()
    expect(page.get_by_test_id("force-status")).to_contain_text("alarm_lamp held on", timeout=10_000)
    expect(lamp).to_have_attribute("data-state", "on", timeout=10_000)
    assert server.get("/api/v1/line/io").json()["forced"][0]["output"] == "alarm_lamp"
    page.mouse.up()
    expect(lamp).to_have_attribute("data-state", "off", timeout=10_000)  # lapsed: the dead-man
    watch.assert_clean()


def test_the_commissioning_screen_runs_under_the_csp(server: Server, browser: Browser) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 800})  # the CSP enforced
    page = context.new_page()
    watch = PageWatch().attach(page)
    try:
        page.goto(server.base + "/")
        page.get_by_test_id("login-username").fill("admin")
        page.get_by_test_id("login-password").fill(ADMIN_PW)
        page.get_by_test_id("login-submit").click()
        page.get_by_test_id("line-state").wait_for(state="visible")
        open_commissioning(page, server)
        page.get_by_test_id("force-arm").wait_for(state="visible")
        assert not [p for p in watch.problems if "Content Security Policy" in p], watch.problems
        watch.assert_clean()
    finally:
        context.close()
