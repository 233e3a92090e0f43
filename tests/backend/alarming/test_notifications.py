"""Notification with real receivers (docs/ALARMS.md "Notification"), on the real app and database: an aiosmtpd
server with STARTTLS and a login gets the e-mail of a yarn break within 5 s with the line, priority, message and
guidance, and the escalation to the second recipient when nobody acknowledges; a webhook checks the HMAC of every
request and sees the retries after it answered 500; a webhook that always fails ends on the dead-letter list; an
SMTP server that hangs delays no alarm; an MQTT broker (mosquitto) gets the JSON; secrets never come back; the
notifier's threads end at ``stop()``, not at their next poll."""

from __future__ import annotations

import datetime as dt
import json
import logging
import shutil
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import pg_server
import pytest
from receivers import MOSQUITTO, blackhole_server, mosquitto, smtp_server, webhook_server
from service_helpers import ADMIN_PASSWORD

from backend.alarming.guidance import GUIDANCE
from backend.context import AppContext
from backend.db.alarm_tables import NotificationDelivery, NotificationEscalation, NotificationRule
from backend.db.tables import AuditEntry
from backend.roles import Role
from backend.settings import Settings

pytestmark = pytest.mark.anyio
Headers = dict[Role, dict[str, str]]
WEBHOOK_KEY = "whk-7f3a9c-not-a-real-key"


@pytest.fixture
def settings(data_dir: Path, postgres: pg_server.PostgresServer | None) -> Settings:
    """Quick retries (0.2 s, 0.4 s, …), a 0.1 s poll, 3 s timeouts."""
    extra: dict[str, Any] = {"db_url": postgres.new_database()} if postgres is not None else {}
    return Settings(data_dir=data_dir, admin_password=ADMIN_PASSWORD, notify_backoff_s=0.2, notify_poll_s=0.1,
                    notify_retries=3, notify_timeout_s=3.0, **extra)


async def post(client: httpx.AsyncClient, h: dict[str, str], path: str, body: Any, status: int = 201) -> Any:
    r = await client.post(f"/api/v1/notifications/{path}", json=body, headers=h)
    assert r.status_code == status, r.text
    return r.json()


def deliveries(ctx: AppContext) -> list[NotificationDelivery]:
    with ctx.sessions() as s:
        return list(s.query(NotificationDelivery).order_by(NotificationDelivery.id))


def wait_for(predicate: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return bool(predicate())


async def test_a_yarn_break_is_mailed_within_5_s_and_escalated_when_nobody_acknowledges(
        client: httpx.AsyncClient, ctx: AppContext, headers: Headers, tmp_path: Path,
        caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    with smtp_server(tmp_path) as smtp:
        channel = await post(client, headers[Role.ADMIN], "channels", {
            "name": "plant-smtp", "kind": "email", "secret": smtp.password,
            "email": {"host": "127.0.0.1", "port": smtp.port, "security": "starttls", "username": smtp.user,
                      "from_address": "line-1@plant.example", "ca_file": str(smtp.ca_file)}})
        assert channel["secret_set"] is True and "secret" not in channel and smtp.password not in json.dumps(channel)
        await post(client, headers[Role.ENGINEER], "rules", {
            "name": "breaks to the shift", "kinds": ["yarn_break", "worker_lost"], "min_priority": "high",
            "escalate_after_s": 2.0,
            "recipients": [{"channel": "plant-smtp", "to": "shift-lead@plant.example"},
                           {"channel": "plant-smtp", "to": "production-manager@plant.example"}]})
        raised_at = time.monotonic()
        alarm = ctx.alarms.raise_alarm("yarn_break", "Yarn break detected: tension 0.02 N, expected 1.00 N")
        assert alarm is not None
        (first,) = smtp.wait(1, 5.0)
        assert first.at - raised_at < 5.0, "the e-mail within 5 s"
        assert first.rcpt == ["shift-lead@plant.example"] and first.authenticated and smtp.logins == [smtp.user]
        assert first.message["Subject"] == ("[R2R line-1] HIGH yarn_break: Yarn break detected: tension 0.02 N, "
                                            "expected 1.00 N")
        text = first.text
        for needle in ("Line:      line-1", "Priority:  high", "Yarn break detected: tension 0.02 N",
                       f"Cause:       {GUIDANCE['yarn_break'].cause}", f"Action:      {GUIDANCE['yarn_break'].action}",
                       "Respond within 5 min."):
            assert needle in text, needle

        mails = smtp.wait(2, 15.0)  # nobody acknowledges: 2 s later the next recipient
        assert [m.rcpt for m in mails] == [["shift-lead@plant.example"], ["production-manager@plant.example"]]
        assert mails[1].at - raised_at >= 2.0, "escalate_after_s after the alarm was raised"
        assert "(escalation 1: not acknowledged)" in mails[1].message["Subject"]
        assert "Escalation step 1: nobody has acknowledged this alarm yet." in mails[1].text
        with ctx.sessions() as s:
            (esc,) = s.query(NotificationEscalation).all()
            assert (esc.step, esc.done) == (1, False) and esc.due_at is not None
        r = await client.post(f"/api/v1/alarms/{alarm.id}/ack", json={"comment": "threading again"},
                              headers=headers[Role.OPERATOR])
        assert r.status_code == 200

        def done() -> bool:
            with ctx.sessions() as s:
                return bool(s.query(NotificationEscalation).one().done)
        assert wait_for(done, 10.0), "acknowledged: the escalation ends (and no one is left anyway)"
        assert len(smtp.mails) == 2

    r = await client.get("/api/v1/notifications/deliveries", params={"alarm_id": alarm.id},
                         headers=headers[Role.VIEWER])
    items = r.json()
    assert [(d["step"], d["event"], d["status"], d["recipient"]) for d in reversed(items)] == [
        (0, "raised", "sent", "shift-lead@plant.example"), (1, "escalated", "sent", "production-manager@plant.example")]
    assert all(len(d["attempts"]) == 1 and d["attempts"][0]["ok"] for d in items)
    with ctx.sessions() as s:
        audit = json.dumps([[e.old, e.new] for e in s.query(AuditEntry)])
    assert smtp.password not in audit and '"secret_set": true' in audit
    assert smtp.password not in caplog.text
    r = await client.get(f"/api/v1/notifications/channels/{channel['id']}", headers=headers[Role.ADMIN])
    assert smtp.password not in r.text


async def test_the_webhook_checks_the_signature_and_sees_the_retries(
        client: httpx.AsyncClient, ctx: AppContext, headers: Headers) -> None:
    with webhook_server(WEBHOOK_KEY, fail_first=2) as hook:
        await post(client, headers[Role.ADMIN], "channels", {"name": "scada-hook", "kind": "webhook",
                                                              "webhook": {"url": hook.url}, "secret": WEBHOOK_KEY})
        await post(client, headers[Role.ENGINEER], "rules", {"name": "all to SCADA",
                                                              "recipients": [{"channel": "scada-hook"}]})
        alarm = ctx.alarms.raise_alarm("tension_high", "Tension high: 1.62 N, limit 1.50 N")
        assert alarm is not None
        got = hook.wait(3, 20.0)
    assert [h.status for h in got] == [500, 500, 204]
    assert all(h.signature_ok for h in got), "every request carries a valid HMAC"
    assert len({h.headers["X-R2R-Delivery"] for h in got}) == 1, "the same delivery, retried"
    assert got[1].at - got[0].at >= 0.19 and got[2].at - got[1].at >= 0.39, "backoff 0.2 s, then 0.4 s"
    body = got[2].json
    assert (body["event"], body["line_id"], body["alarm"]["id"], body["alarm"]["priority"]) == (
        "alarm.raised", "line-1", alarm.id, "high")
    assert body["alarm"]["guidance"]["action"] == GUIDANCE["tension_high"].action
    assert not any(__import__("backend.alarming.notify.channels", fromlist=["x"]).signature(
        "wrong-key", h.body, int(h.headers["X-R2R-Signature"].split(",")[0][2:])).endswith(
        h.headers["X-R2R-Signature"].split("v1=")[1]) for h in got), "a wrong key would not verify"
    assert wait_for(lambda: deliveries(ctx)[0].status == "sent", 5.0)
    (d,) = deliveries(ctx)
    assert [a["ok"] for a in d.attempts] == [False, False, True] and "HTTP 500" in d.attempts[0]["detail"]


async def test_an_attempt_of_a_delivery_not_yet_due_sends_nothing(
        client: httpx.AsyncClient, ctx: AppContext, headers: Headers) -> None:
    """A poll reads the due deliveries, then submits them: when a delivery's attempt ended in between (and set
    its backoff), the submitted attempt must not send at once (seen: two requests 11 ms apart under load)."""
    with webhook_server(WEBHOOK_KEY, fail_first=1) as hook:
        await post(client, headers[Role.ADMIN], "channels", {"name": "scada-hook", "kind": "webhook",
                                                              "webhook": {"url": hook.url}, "secret": WEBHOOK_KEY})
        await post(client, headers[Role.ENGINEER], "rules", {"name": "all to SCADA",
                                                              "recipients": [{"channel": "scada-hook"}]})
        assert ctx.alarms.raise_alarm("tension_high", "Tension high: 1.62 N, limit 1.50 N") is not None
        assert wait_for(lambda: [d.status for d in deliveries(ctx)] == ["retrying"], 10.0)
        (d,) = deliveries(ctx)
        with ctx.sessions() as s:  # its backoff made long enough to look at (0.2 s in this module)
            s.get(NotificationDelivery, d.id).next_attempt_at = dt.datetime.now(dt.UTC) + dt.timedelta(seconds=60)
            s.commit()
        assert ctx.notifier is not None and ctx.notifier.attempt(d.id) == "retrying"
        assert len(hook.hooks) == 1, "the attempt sent before its backoff"
        with ctx.sessions() as s:
            s.get(NotificationDelivery, d.id).next_attempt_at = dt.datetime.now(dt.UTC)
            s.commit()
        hook.wait(2, 20.0)
    assert wait_for(lambda: deliveries(ctx)[0].status == "sent", 5.0)
    assert [a["ok"] for a in deliveries(ctx)[0].attempts] == [False, True]


async def test_a_webhook_that_keeps_failing_ends_on_the_dead_letter_list(
        client: httpx.AsyncClient, ctx: AppContext, headers: Headers) -> None:
    with webhook_server(WEBHOOK_KEY, always_fail=True) as hook:
        await post(client, headers[Role.ADMIN], "channels", {"name": "down-hook", "kind": "webhook",
                                                              "webhook": {"url": hook.url}, "secret": WEBHOOK_KEY})
        await post(client, headers[Role.ENGINEER], "rules", {"name": "urgent only", "min_priority": "urgent",
                                                              "recipients": [{"channel": "down-hook"}]})
        assert ctx.alarms.raise_alarm("tension_high", "not urgent: no rule matches") is not None
        ctx.alarms.raise_alarm("worker_lost", "Control worker lost (pid 4711)")
        assert wait_for(lambda: [d.status for d in deliveries(ctx)] == ["dead"], 20.0)
        assert len(hook.hooks) == 4, "the first attempt and 3 retries"
        r = await client.get("/api/v1/notifications/deliveries", params={"status": "dead"},
                             headers=headers[Role.VIEWER])
        (dead,) = r.json()
        assert len(dead["attempts"]) == 4 and r.headers["x-total-count"] == "1"
        r = await client.post(f"/api/v1/notifications/deliveries/{dead['id']}/retry", headers=headers[Role.ENGINEER])
        assert r.status_code == 202, r.text
        assert wait_for(lambda: len(deliveries(ctx)[0].attempts) == 5, 10.0) and len(hook.hooks) == 5
        assert wait_for(lambda: deliveries(ctx)[0].status == "dead", 5.0)


async def test_a_hanging_smtp_server_delays_no_alarm(client: httpx.AsyncClient, ctx: AppContext,
                                                     headers: Headers) -> None:
    """The SMTP server accepts and never answers (3 s timeout per attempt): ten alarms are raised, stored and
    published while the first message is still stuck in its attempt."""
    with blackhole_server() as port:
        await post(client, headers[Role.ADMIN], "channels", {"name": "hung-smtp", "kind": "email", "email": {
            "host": "127.0.0.1", "port": port, "security": "none", "from_address": "line-1@plant.example"}})
        await post(client, headers[Role.ENGINEER], "rules", {"name": "everything",
                                                              "recipients": [{"channel": "hung-smtp", "to": "a@b.c"}]})
        published: list[int] = []
        stop = ctx.events.subscribe(lambda e: published.append(e.data["id"]) if e.topic == "alarm" else None)
        try:
            ids = []
            for k in range(10):
                alarm = ctx.alarms.raise_alarm("recorder_lag", f"samples lost #{k}", momentary=True)
                assert alarm is not None
                ids.append(alarm.id)
        finally:
            stop()
        assert published == ids
        rows = deliveries(ctx)
        assert all(not d.attempts for d in rows), "no attempt has finished: the alarms did not wait for one"
        assert wait_for(lambda: any(d.attempts for d in deliveries(ctx)), 15.0)
        first = next(d for d in deliveries(ctx) if d.attempts)
        assert first.status == "retrying" and "timed out" in first.attempts[0]["detail"]


@pytest.mark.skipif(not shutil.which(MOSQUITTO) and not Path(MOSQUITTO).exists(),
                    reason="no mosquitto broker (apt-get install mosquitto; make test installs it)")
async def test_an_mqtt_broker_gets_the_alarm_as_json(client: httpx.AsyncClient, ctx: AppContext, headers: Headers,
                                                     tmp_path: Path) -> None:
    from paho.mqtt import client as mqtt

    with mosquitto(tmp_path) as port:
        got: list[tuple[str, dict[str, Any]]] = []
        subscribed = threading.Event()
        sub = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2)
        sub.on_connect = lambda c, u, f, rc, p: c.subscribe("site/r2r/#", qos=1)
        sub.on_subscribe = lambda c, u, mid, rc, p: subscribed.set()
        sub.on_message = lambda c, u, m: got.append((m.topic, json.loads(m.payload)))
        sub.connect("127.0.0.1", port)
        sub.loop_start()
        try:
            assert subscribed.wait(10)
            await post(client, headers[Role.ADMIN], "channels", {"name": "site-broker", "kind": "mqtt", "mqtt": {
                "broker_url": f"mqtt://127.0.0.1:{port}", "topic": "site/r2r/line-1/alarms"}})
            await post(client, headers[Role.ENGINEER], "rules", {
                "name": "to the broker", "recipients": [{"channel": "site-broker", "to": "maintenance"}]})
            alarm = ctx.alarms.raise_alarm("disk_space_low", "Disk space low: 420 MB free")
            assert alarm is not None
            assert wait_for(lambda: len(got) == 1, 10.0)
        finally:
            sub.loop_stop()
            sub.disconnect()
    topic, body = got[0]
    assert topic == "site/r2r/line-1/alarms/maintenance"
    assert (body["alarm"]["kind"], body["alarm"]["message"], body["line_id"]) == (
        "disk_space_low", "Disk space low: 420 MB free", "line-1")
    assert body["alarm"]["guidance"]["cause"] == GUIDANCE["disk_space_low"].cause
    assert wait_for(lambda: deliveries(ctx)[0].status == "sent", 5.0)


async def test_channels_and_rules_refuse_bad_input(client: httpx.AsyncClient, headers: Headers) -> None:
    adm, eng = headers[Role.ADMIN], headers[Role.ENGINEER]
    body = await post(client, adm, "channels", {"name": "x", "kind": "email", "email": {
        "host": "h", "security": "none", "username": "u", "from_address": "a@b"}}, 422)
    assert "never sent in clear" in body["errors"][0]["message"]
    body = await post(client, adm, "channels", {"name": "x", "kind": "email", "webhook": {"url": "http://x/y"}}, 422)
    assert "takes its settings under 'email'" in body["errors"][0]["message"]
    body = await post(client, adm, "channels", {"name": "m", "kind": "mqtt", "mqtt": {"broker_url": "tcp://h:1"}},
                      422)
    assert body["errors"][0]["field"] == "mqtt.broker_url"
    assert (await client.post("/api/v1/notifications/channels", headers=eng, json={})).status_code == 403
    body = await post(client, eng, "rules", {"name": "r", "recipients": [{"channel": "nope"}]}, 422)
    assert body["errors"][0]["field"] == "recipients.0.channel" and "no channel named 'nope'" in \
        body["errors"][0]["message"]
    body = await post(client, eng, "rules", {"name": "r", "kinds": ["yarn_brake"], "recipients": [
        {"channel": "nope"}]}, 422)
    assert body["errors"][0]["field"] == "kinds"
    body = await post(client, eng, "rules", {"name": "r", "escalate_after_s": 0.5, "recipients": [
        {"channel": "nope", "shifts": [{"days": ["mon"], "start": "06:00", "end": "25:00"}]}]}, 422)
    assert {e["field"] for e in body["errors"]} == {"escalate_after_s", "recipients[0].shifts[0].end"}
    r = await client.get("/api/v1/notifications/rules", headers=headers[Role.VIEWER])
    assert r.status_code == 200 and r.json() == []


async def test_another_line_s_rules_and_deliveries_are_404_by_id(client: httpx.AsyncClient, ctx: AppContext,
                                                                headers: Headers) -> None:
    """Rules and deliveries belong to a line: by id, another line's are not found, and nothing is changed or
    retried through this line's service (channels are the site's, shared)."""
    adm, eng, viewer = headers[Role.ADMIN], headers[Role.ENGINEER], headers[Role.VIEWER]
    await post(client, adm, "channels", {"name": "hook", "kind": "webhook", "enabled": False,
                                         "webhook": {"url": "http://127.0.0.1:9/x"}})
    here = await post(client, eng, "rules", {"name": "here", "recipients": [{"channel": "hook"}]})
    there = await post(client, eng, "rules", {"name": "there", "line_id": "line-2",
                                              "recipients": [{"channel": "hook"}]})
    assert here["line_id"] == ctx.settings.line_id and there["line_id"] == "line-2"
    with ctx.sessions() as s:
        other = NotificationDelivery(line_id="line-2", alarm_id=None, rule_id=there["id"], channel_id=None,
                                     channel="hook", recipient="", step=0, event="test", status="dead", attempts=[],
                                     payload={}, created_at=dt.datetime.now(dt.UTC), next_attempt_at=None)
        s.add(other)
        s.commit()
        other_id = other.id
    base = "/api/v1/notifications"
    assert (await client.get(f"{base}/rules/{here['id']}", headers=viewer)).status_code == 200
    for method, path, who, body in (
            ("GET", f"rules/{there['id']}", viewer, None),
            ("PUT", f"rules/{there['id']}", eng, {"name": "taken over", "recipients": [{"channel": "hook"}]}),
            ("DELETE", f"rules/{there['id']}", eng, None),
            ("GET", f"deliveries/{other_id}", viewer, None),
            ("POST", f"deliveries/{other_id}/retry", eng, None)):
        r = await client.request(method, f"{base}/{path}", headers=who, json=body)
        assert r.status_code == 404 and "line-2" not in r.text and "no notification" in r.text, (method, path, r.text)
    listed = (await client.get(f"{base}/deliveries", headers=viewer)).json()
    assert other_id not in [d["id"] for d in listed]
    with ctx.sessions() as s:
        assert s.get(NotificationDelivery, other_id).status == "dead", "not retried"
        assert s.get(NotificationRule, there["id"]).name == "there", "not changed, not deleted"


def test_stop_ends_the_notifier_threads_at_once_not_at_their_next_poll(sessions: Any) -> None:
    """A 30 s poll: ``stop()`` wakes the waiting threads instead of waiting for the poll (a service's shutdown
    waited a whole poll period for them)."""
    from backend.alarming.notify.dispatcher import Notifier, NotifySettings
    from backend.alarming.notify.secrets import SecretBox
    from backend.platform.events import EventBus

    notifier = Notifier(sessions, EventBus(), line_id="line-1", settings=NotifySettings(poll_s=30.0))
    notifier.start(SecretBox("a-test-service-key-of-enough-length"))
    threads = list(notifier._threads)
    assert threads and all(t.is_alive() for t in threads)
    started = time.monotonic()
    notifier.stop(timeout_s=20.0)
    assert not any(t.is_alive() for t in threads)
    assert time.monotonic() - started < 10.0, "stop() waited for the next poll"
