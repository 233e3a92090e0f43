"""The 3D twin: its geometry and colour scale (pure), a frame → pose, the real viser scene it builds
and changes, the port viser really bound, the health key, and the stream hub's frame listener."""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from hypothesis import given
from hypothesis import strategies as st
from service_helpers import ADMIN_PASSWORD, asgi_client, cheap_passwords

from backend.app import create_app
from backend.services.line import NoWorkerLineService
from backend.services.stream import StreamHub
from backend.services.twin import (
    GREY,
    TENSION_STOPS,
    TRIP_RED,
    Twin,
    TwinScene,
    pose_of,
    rot_axis_y,
    tension_rgb,
    upper_tangent,
)
from backend.settings import Settings


def frame(state: str = "running", n: int = 40, **last: float) -> dict[str, Any]:
    signals = {k: {"min": v, "max": v, "last": v} for k, v in last.items()}
    return {"type": "frame", "n": n, "state": state, "signals": signals}


@given(st.floats(0.005, 0.09), st.floats(0.005, 0.09), st.floats(-0.2, 0.2), st.floats(0.12, 0.6))
def test_upper_tangent_touches_both_circles_above_the_line_of_centres(r1: float, r2: float, dz: float,
                                                                      dx: float) -> None:
    c1, c2 = (0.0, 0.0), (dx, dz)
    p1, p2 = upper_tangent(c1, r1, c2, r2)
    assert math.dist(p1, c1) == pytest.approx(r1, abs=1e-12) and math.dist(p2, c2) == pytest.approx(r2, abs=1e-12)
    tx, tz = p2[0] - p1[0], p2[1] - p1[1]
    for p, c in ((p1, c1), (p2, c2)):  # the radius at each touching point is normal to the yarn
        assert (p[0] - c[0]) * tx + (p[1] - c[1]) * tz == pytest.approx(0.0, abs=1e-12)
    # both touching points lie on the upper side of the line of centres
    ux, uz = dx / math.hypot(dx, dz), dz / math.hypot(dx, dz)
    for p, c in ((p1, c1), (p2, c2)):
        assert -(p[0] - c[0]) * uz + (p[1] - c[1]) * ux > 0


def test_upper_tangent_refuses_nested_circles() -> None:
    with pytest.raises(ValueError, match="no common outer tangent"):
        upper_tangent((0.0, 0.0), 0.1, (0.05, 0.0), 0.01)


def test_tension_colour_scale_runs_from_its_first_to_its_last_stop_and_clamps() -> None:
    assert tension_rgb(0.0, 2.0) == TENSION_STOPS[0][1] and tension_rgb(2.0, 2.0) == TENSION_STOPS[-1][1]
    assert tension_rgb(-1.0, 2.0) == TENSION_STOPS[0][1] and tension_rgb(9.0, 2.0) == TENSION_STOPS[-1][1]
    assert tension_rgb(None, 2.0) == GREY and tension_rgb(math.nan, 2.0) == GREY
    mid = tension_rgb(0.35 * 2.0, 2.0)
    assert mid == TENSION_STOPS[1][1]
    assert tension_rgb(1.0, 2.0) != tension_rgb(1.2, 2.0)  # a tension change is a colour change


def test_roll_quaternion_is_a_unit_rotation_that_puts_the_cylinder_axis_on_y() -> None:
    for angle in (0.0, 0.7, math.pi, 5.0):
        w, x, y, z = rot_axis_y(angle)
        assert w * w + x * x + y * y + z * z == pytest.approx(1.0)
        # rotate the local z axis (0, 0, 1): v' = q v q*
        vx = 2 * (x * z + w * y)
        vy = 2 * (y * z - w * x)
        vz = 1 - 2 * (x * x + y * y)
        assert (abs(vx), abs(vy), abs(vz)) == pytest.approx((0.0, 1.0, 0.0), abs=1e-12)


def test_pose_follows_the_frame_and_highlights_the_tripped_axis() -> None:
    p = pose_of(frame(radius_u_m=0.07, radius_r_m=0.035, omega_u_rad_s=11.0, omega_r_rad_s=-20.0,
                      tension_meas_n=1.2), None)
    assert (p.radius_u_m, p.radius_r_m, p.omega_u_rad_s, p.omega_r_rad_s) == (0.07, 0.035, 11.0, -20.0)
    assert p.tension_n == 1.2
    assert p.highlight is None and p.state == "running"
    idle = pose_of(frame(n=0, state="idle"), None, p)  # a frame without records keeps the values
    assert (idle.radius_u_m, idle.tension_n, idle.state) == (0.07, 1.2, "idle")
    assert pose_of(frame(state="tripped"), "yarn_break", p).highlight == "yarn"
    assert pose_of(frame(state="tripped"), "rewinder_power_loss", p).highlight == "rewinder"
    assert pose_of(frame(state="tripped"), "encoder_loss_unwinder", p).highlight == "unwinder"
    assert pose_of(frame(state="tripped"), "estop", p).highlight is None  # no single axis
    assert pose_of(frame(state="running"), "yarn_break", p).highlight is None  # only while tripped
    clamped = pose_of(frame(radius_u_m=5.0, radius_r_m=-1.0), None)
    assert (clamped.radius_u_m, clamped.radius_r_m) == (0.2, 0.005)


@pytest.fixture
def taken_port() -> Iterator[int]:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        yield s.getsockname()[1]


def test_real_viser_twin_reports_the_port_it_bound_and_changes_the_scene(taken_port: int) -> None:
    twin = Twin("127.0.0.1", taken_port, update_hz=30.0, trip_kind=lambda: "rewinder_power_loss")
    twin.start()
    try:
        assert twin.port is not None and twin.port != taken_port  # viser moved on; we say where
        assert twin.url == f"http://127.0.0.1:{twin.port}/"
        r = httpx.get(twin.url, timeout=10)
        assert r.status_code == 200 and "<html" in r.text.lower()  # viser's own viewer page
        status = twin.status()
        assert status.running and status.clients == 0
        scene = twin.scene
        assert isinstance(scene, TwinScene)
        pose = pose_of(frame(radius_u_m=0.066, radius_r_m=0.041, omega_u_rad_s=10.0, omega_r_rad_s=16.0,
                             tension_meas_n=1.0), None)
        scene.apply(pose, 0.04)
        assert scene.h["unwinder_roll"].radius == pytest.approx(0.066)
        assert scene.h["rewinder_roll"].radius == pytest.approx(0.041)
        assert scene.angle_u == pytest.approx(0.4) and scene.angle_r == pytest.approx(0.64)
        assert tuple(scene.h["yarn"].colors[0][0]) == tension_rgb(1.0, 2.0)
        points = scene.h["yarn"].points
        assert points.shape == (2, 2, 3)
        tripped = pose_of(frame(state="tripped"), "rewinder_power_loss", pose)
        scene.apply(tripped, 0.04)
        assert tuple(scene.h["rewinder_roll"].color) == TRIP_RED and tuple(scene.h["unwinder_roll"].color) == GREY
        assert "TRIPPED" in scene.h["rewinder_label"].text
        # with nobody watching, a step only advances the angles
        twin.on_frame(frame(omega_u_rad_s=1.0, omega_r_rad_s=1.0))
        assert twin.step(0.04) is False and twin.updates == 0
    finally:
        twin.stop()
    assert twin.status().running is False and twin.url is None


def test_twin_update_rate_is_limited_to_30_hz() -> None:
    with pytest.raises(ValueError, match="≤ 30"):
        Twin("127.0.0.1", 0, update_hz=31.0)


@pytest.mark.anyio
@pytest.mark.parametrize("enabled, detail", [(True, "without a control worker"), (False, "turned off")])
async def test_health_says_why_the_twin_is_not_running(tmp_path: Any, enabled: bool, detail: str) -> None:
    settings = Settings(data_dir=tmp_path / "data", admin_password=ADMIN_PASSWORD, twin_enabled=enabled)
    app = create_app(settings, line=NoWorkerLineService(), passwords=cheap_passwords())
    async with app.router.lifespan_context(app), asgi_client(app) as client:
        twin = (await client.get("/api/v1/health")).json()["twin"]
    assert twin["enabled"] is enabled and twin["running"] is False and twin["url"] is None
    assert detail in twin["detail"]


@pytest.mark.anyio
async def test_stream_hub_frame_listeners_get_every_frame_and_a_failing_one_is_skipped() -> None:
    hub = StreamHub(lambda: None, lambda: 0, frame_hz=50.0)
    got: list[dict[str, Any]] = []

    def broken(f: Any) -> None:
        raise RuntimeError("listener bug")

    hub.add_frame_listener(broken)
    remove = hub.add_frame_listener(lambda f: got.append(dict(f)))
    await hub.start()
    try:
        for _ in range(200):
            if len(got) >= 3:
                break
            await asyncio.sleep(0.02)
        assert len(got) >= 3 and [f["seq"] for f in got] == list(range(1, len(got) + 1))
        assert got[0]["live"] is False and got[0]["n"] == 0
        remove()
        seen = len(got)
        await asyncio.sleep(0.1)
        assert len(got) == seen
    finally:
        await hub.stop()
