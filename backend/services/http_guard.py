"""uvicorn's h11 protocol with a deadline on the request head (slow-loris headers).

uvicorn closes an idle keep-alive connection after ``timeout_keep_alive``, but any byte cancels that
timer, and a connection that never completes its first request line and headers has no timer at all:
a client trickling one header byte every few seconds holds a connection forever (measured: still open
after 30 s with uvicorn 0.57). This protocol closes a connection whose request head is not complete
``head_timeout_s`` after it connected or after its previous response ended. Once the head is in, the
body's own deadline applies (``backend.middleware.limits``); a connection upgraded to a WebSocket is no
longer this protocol's and is left alone (the stream has its own 5 s authentication deadline).
"""

from __future__ import annotations

import asyncio

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol


class HeadDeadlineH11Protocol(H11Protocol):
    head_timeout_s: float = 10.0
    _head_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_deadline()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._arm_head_deadline()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
        super().connection_lost(exc)

    def _arm_head_deadline(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
        self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_deadline)

    def _head_deadline(self) -> None:
        self._head_timer = None
        if self.transport.is_closing() or self.transport.get_protocol() is not self:
            return  # closed already, or now a WebSocket
        if self.conn.their_state is h11.IDLE:  # no complete request head since the deadline was armed
            self.logger.info("closing a connection whose request head did not arrive within %g s",
                             self.head_timeout_s)
            self.transport.close()


def protocol_with(head_timeout_s: float) -> type[HeadDeadlineH11Protocol]:
    """The protocol class for uvicorn's ``http=`` with this deadline."""
    return type("HeadDeadlineH11Protocol", (HeadDeadlineH11Protocol,), {"head_timeout_s": head_timeout_s})
