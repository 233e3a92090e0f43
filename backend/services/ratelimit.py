"""Sliding-window rate limiter for login attempts (in memory, per process).

Failed attempts are counted per key (``username|client``) over the last ``window_s`` seconds; once
``limit`` of them are in the window, further attempts are refused until the oldest leaves it. The
clock is injected so tests step time instead of sleeping.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable


class SlidingWindowLimiter:
    def __init__(self, limit: int, window_s: float, clock: Callable[[], float] = time.monotonic,
                 max_keys: int = 10_000) -> None:
        if limit < 1 or window_s <= 0:
            raise ValueError(f"limit {limit} must be ≥ 1 and window_s {window_s} s > 0")
        self.limit, self.window_s, self._clock, self._max_keys = limit, window_s, clock, max_keys
        self._hits: dict[str, deque[float]] = {}
        self._lock = threading.Lock()

    def _window(self, key: str, now: float) -> deque[float]:
        hits = self._hits.get(key)
        if hits is None:
            if len(self._hits) >= self._max_keys:
                self._prune(now)
            hits = self._hits[key] = deque()
        while hits and hits[0] <= now - self.window_s:
            hits.popleft()
        return hits

    def _prune(self, now: float) -> None:
        for k in [k for k, h in self._hits.items() if not h or h[-1] <= now - self.window_s]:
            del self._hits[k]
        while len(self._hits) >= self._max_keys:  # still full of live keys: drop the oldest
            del self._hits[next(iter(self._hits))]

    def retry_after_s(self, key: str, limit: int | None = None) -> float | None:
        """Seconds until ``key`` may try again, or ``None`` if it may try now (``limit``: this key's own
        limit instead of the limiter's, e.g. a per-address key beside per-user ones)."""
        with self._lock:
            now = self._clock()
            hits = self._window(key, now)
            if len(hits) < (limit or self.limit):
                return None
            return max(hits[0] + self.window_s - now, 0.0)

    def hit(self, key: str) -> None:
        """Count one failed attempt."""
        with self._lock:
            now = self._clock()
            self._window(key, now).append(now)

    def reset(self, key: str) -> None:
        with self._lock:
            self._hits.pop(key, None)
