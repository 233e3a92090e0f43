"""Units of the service layer: tokens, the login limiter, the Prometheus text writer."""

from __future__ import annotations

import base64
import json

import pytest

from backend.roles import Role
from backend.services.metrics import Counter, Histogram, Registry
from backend.services.ratelimit import SlidingWindowLimiter
from backend.services.tokens import InvalidTokenError, TokenSigner


def test_token_round_trip_and_rejections() -> None:
    now = [1_000_000.0]
    signer = TokenSigner("k" * 40, clock=lambda: now[0])
    token = signer.issue(user_id=7, username="olga", role=Role.OPERATOR, token_version=3, kind="session",
                         ttl_s=60, csrf="c")
    claims = signer.verify(token, "session")
    assert (claims.user_id, claims.username, claims.role, claims.token_version, claims.csrf) == (
        7, "olga", Role.OPERATOR, 3, "c")
    assert claims.expires_at - claims.issued_at == 60
    with pytest.raises(InvalidTokenError, match="where a access token"):
        signer.verify(token, "access")
    with pytest.raises(InvalidTokenError, match="bad signature"):
        TokenSigner("x" * 40, clock=lambda: now[0]).verify(token, "session")
    head, body, sig = token.split(".")
    payload = json.loads(base64.urlsafe_b64decode(body + "=="))
    payload["role"] = "admin"
    forged_body = base64.urlsafe_b64encode(json.dumps(payload).encode()).rstrip(b"=").decode()
    with pytest.raises(InvalidTokenError, match="bad signature"):
        signer.verify(f"{head}.{forged_body}.{sig}", "session")
    none_head = base64.urlsafe_b64encode(b'{"alg":"none","typ":"JWT"}').rstrip(b"=").decode()
    with pytest.raises(InvalidTokenError):
        signer.verify(f"{none_head}.{body}.", "session")
    now[0] += 60.0
    with pytest.raises(InvalidTokenError, match="expired"):
        signer.verify(token, "session")


def test_limiter_sliding_window() -> None:
    now = [0.0]
    lim = SlidingWindowLimiter(3, 10.0, clock=lambda: now[0])
    for t in (0.0, 1.0, 2.0):
        now[0] = t
        assert lim.retry_after_s("k") is None
        lim.hit("k")
    assert lim.retry_after_s("k") == pytest.approx(8.0)
    assert lim.retry_after_s("other") is None
    now[0] = 10.0  # the hit at t=0 has left the window
    assert lim.retry_after_s("k") is None
    lim.hit("k")
    assert lim.retry_after_s("k") == pytest.approx(1.0)
    lim.reset("k")
    assert lim.retry_after_s("k") is None


def test_limiter_memory_is_bounded() -> None:
    lim = SlidingWindowLimiter(1, 10.0, clock=lambda: 0.0, max_keys=100)
    for i in range(1000):
        lim.hit(f"user{i}")
    assert len(lim._hits) <= 100


def test_prometheus_exposition() -> None:
    reg = Registry()
    c = reg.add(Counter("x_total", "Things.", ("route",)))
    h = reg.add(Histogram("lat_seconds", "Latency.", ("route",), buckets=(0.1, 1.0)))
    c.inc('/a"b')
    c.inc('/a"b', amount=2)
    for v in (0.05, 0.5, 5.0):
        h.observe(v, "/r")
    assert reg.render().splitlines() == [
        "# HELP x_total Things.", "# TYPE x_total counter", 'x_total{route="/a\\"b"} 3',
        "# HELP lat_seconds Latency.", "# TYPE lat_seconds histogram",
        'lat_seconds_bucket{route="/r",le="0.1"} 1', 'lat_seconds_bucket{route="/r",le="1"} 2',
        'lat_seconds_bucket{route="/r",le="+Inf"} 3', 'lat_seconds_sum{route="/r"} 5.55',
        'lat_seconds_count{route="/r"} 3']
