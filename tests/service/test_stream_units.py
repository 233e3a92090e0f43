"""The stream's pure parts (frame summary, events, origin check), its fan-out policy, and the gauge hook."""

from __future__ import annotations

import asyncio
import json
import math

import numpy as np
import pytest

from backend.api.stream import origin_problem
from backend.services.frames import SIGNALS, FrameBuilder, state_name, summarize, validate_event
from backend.services.metrics import Registry
from backend.services.stream import Outgoing, StreamHub
from control_core.errors import ConfigError
from control_core.runtime.telemetry import LineState, empty_records


def records(tension_n: list[float], *, start_tick: int = 0, state: LineState = LineState.RUNNING,
            run_id: int = 5) -> np.ndarray:
    rec = empty_records(len(tension_n))
    rec["tick"] = np.arange(start_tick, start_tick + len(tension_n))
    rec["t_s"] = rec["tick"] * 1e-3
    rec["tension_meas_n"] = tension_n
    rec["state"], rec["run_id"] = int(state), run_id
    return rec


def test_summarize_keeps_a_one_sample_spike_and_maps_non_finite_to_none() -> None:
    rec = records([1.0, 1.01, 37.5, 0.99, 1.0])
    rec["threshold_tension_n"] = math.inf
    s = summarize(rec)
    assert set(s) == set(SIGNALS) and "t_s" not in s
    assert s["tension_meas_n"] == {"min": 0.99, "max": 37.5, "last": 1.0}
    assert s["tension_true_n"] == {"min": None, "max": None, "last": None}  # NaN everywhere (hardware)
    assert s["threshold_tension_n"]["max"] is None
    rec["tension_true_n"][1] = 2.0  # NaN is skipped, not propagated
    assert summarize(rec)["tension_true_n"] == {"min": 2.0, "max": 2.0, "last": None}
    assert summarize(rec[:0]) == {}


def test_frame_builder_spans_the_records_since_the_last_frame() -> None:
    b = FrameBuilder()
    b.add(records([1.0, 2.0], start_tick=10), skipped=3)
    b.add(records([0.5], start_tick=12, run_id=0, state=LineState.TRIPPED))
    f = b.take(live=True)
    assert (f["seq"], f["n"], f["skipped"], f["tick"], f["t_s"]) == (1, 3, 3, [10, 12], [0.01, 0.012])
    assert (f["state"], f["run_id"], f["live"]) == ("tripped", None, True)
    assert f["signals"]["tension_meas_n"] == {"min": 0.5, "max": 2.0, "last": 0.5}  # type: ignore[index]
    empty = b.take(live=False)  # nothing new: the last state is kept, no signals
    assert (empty["seq"], empty["n"], empty["skipped"], empty["signals"], empty["t_s"]) == (2, 0, 0, {}, None)
    assert empty["state"] == "tripped" and empty["live"] is False
    assert state_name(99) == "unknown_99"


@pytest.mark.parametrize("event, match", [
    ({"type": "trip"}, "type"), ({"kind": "x"}, "type"), ({"type": "state"}, "state"),
    ({"type": "state", "state": ""}, "state"), ({"type": "alarm", "id": 1}, "kind")])
def test_invalid_events_are_refused(event: dict[str, object], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        validate_event(event)


@pytest.mark.parametrize("origin, host, ok", [
    ("http://127.0.0.1:8000", "127.0.0.1:8000", True),
    ("http://LOCALHOST:8000/", "localhost:8000", True),
    ("http://plant-hmi", "plant-hmi:80", True),
    ("https://plant-hmi:443", "plant-hmi", True),
    ("http://hmi.example:8080", "127.0.0.1:8000", True),  # listed
    ("http://127.0.0.1:8001", "127.0.0.1:8000", False),
    ("http://evil.example", "127.0.0.1:8000", False),
    ("null", "127.0.0.1:8000", False),
    ("file://", "127.0.0.1:8000", False),
    ("http://127.0.0.1:8000", None, False),
])
def test_origin_check(origin: str, host: str | None, ok: bool) -> None:
    assert (origin_problem(origin, host, ["http://hmi.example:8080/"]) is None) is ok


def test_hub_settings_are_checked() -> None:
    with pytest.raises(ConfigError, match="frame_hz"):
        StreamHub(lambda: None, lambda: 0, frame_hz=10.0)
    with pytest.raises(ConfigError, match="queue_messages"):
        StreamHub(lambda: None, lambda: 0, queue_messages=1)


def test_a_full_queue_drops_that_client_only() -> None:
    async def scenario() -> None:
        hub = StreamHub(lambda: None, lambda: 0, queue_messages=4)
        await hub.start()  # no worker: frames with n = 0 every 40 ms
        try:
            stuck, reader = hub.subscribe("stuck"), hub.subscribe("reader")
            got = 0
            deadline = asyncio.get_running_loop().time() + 0.6
            while asyncio.get_running_loop().time() < deadline:
                try:
                    await asyncio.wait_for(reader.queue.get(), 0.1)
                    got += 1
                except TimeoutError:
                    pass
            assert stuck.dropped.is_set() and (stuck.close_code, stuck.queue.qsize()) == (1013, 4)
            assert "too slow" in stuck.close_reason
            assert not reader.dropped.is_set() and got >= 10
            assert hub.client_count == 1 and hub.clients_dropped.value("slow") == 1
        finally:
            await hub.stop()
        assert reader.close_code == 1001  # shutdown closes the rest

    asyncio.run(scenario())


def test_state_events_before_start_are_replayed() -> None:
    async def scenario() -> Outgoing:
        hub = StreamHub(lambda: None, lambda: 0, wall_clock=lambda: 0.0)
        hub.publish_event({"type": "state", "state": "idle"})
        return await hub.subscribe("late").queue.get()

    item = asyncio.run(scenario())
    assert item.kind == "event" and item.is_state
    assert json.loads(item.text) == {"type": "event", "seq": 1, "at": "1970-01-01T00:00:00.000Z",
                                     "event": {"type": "state", "state": "idle"}}


def test_register_gauge_renders_and_survives_a_broken_gauge() -> None:
    reg = Registry()
    values: list[float | None] = [3.5]
    reg.register_gauge("r2r_recorder_lag_records", "Records not yet stored.", lambda: values[0])

    def broken() -> float:
        raise RuntimeError("boom")

    reg.register_gauge("r2r_broken", "Always fails.", broken)
    text = reg.render()
    assert "# TYPE r2r_recorder_lag_records gauge\nr2r_recorder_lag_records 3.5\n" in text
    assert "r2r_metrics_gauge_errors_total 1" in text and "\nr2r_broken " not in text
    values[0] = None
    assert "\nr2r_recorder_lag_records " not in reg.render()  # no value now → no sample
    with pytest.raises(ValueError, match="already registered"):
        reg.register_gauge("r2r_recorder_lag_records", "again", lambda: 1.0)
    with pytest.raises(ValueError, match="invalid"):
        reg.register_gauge("r2r recorder", "bad name", lambda: 1.0)
