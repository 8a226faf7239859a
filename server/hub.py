"""Publish-subscribe for websocket clients with bounded queues.

``publish`` never awaits: a client whose queue is full is dropped on the spot, so a slow
browser can never slow the learning loop or the other clients.
"""
from __future__ import annotations

import asyncio
import logging
import contextlib
from collections.abc import Awaitable
from typing import Any

from server.persistence import dumps

log = logging.getLogger(__name__)


class Subscriber:
    """One client's outbox. ``get`` returns None once the client was dropped or closed."""

    def __init__(self, hub: "Hub", maxsize: int) -> None:
        self._hub = hub
        self.queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize=maxsize)
        self.dropped = asyncio.Event()  # set when the client fell behind (or the hub closed)
        self.reason = ""

    def offer(self, text: str) -> bool:
        """Queue one message; on overflow drop this client. False if it is (now) dropped."""
        if self.dropped.is_set():
            return False
        try:
            self.queue.put_nowait(text)
            return True
        except asyncio.QueueFull:
            self.drop("too slow: outbox full")
            return False

    def drop(self, reason: str) -> None:
        if self.dropped.is_set():
            return
        self.reason = reason
        self.dropped.set()
        # Free the queue so the sentinel fits and memory is released at once.
        while not self.queue.empty():
            self.queue.get_nowait()
        self.queue.put_nowait(None)
        self._hub.discard(self)

    async def get(self) -> str | None:
        return await self.queue.get()

    def close(self) -> None:
        self._hub.discard(self)


class Hub:
    """The set of connected clients."""

    def __init__(self, maxsize: int = 256) -> None:
        self.maxsize = maxsize
        self._subs: set[Subscriber] = set()
        self.dropped_total = 0

    def __len__(self) -> int:
        return len(self._subs)

    def subscribe(self) -> Subscriber:
        sub = Subscriber(self, self.maxsize)
        self._subs.add(sub)
        return sub

    def discard(self, sub: Subscriber) -> None:
        if sub in self._subs:
            self._subs.discard(sub)
            if sub.dropped.is_set() and sub.reason != "closing":
                self.dropped_total += 1
                log.warning("dropped a websocket client: %s", sub.reason)

    def publish(self, message: dict[str, Any]) -> None:
        """Send to every client; encodes once, never blocks."""
        if not self._subs:
            return
        text = dumps(message)
        for sub in list(self._subs):
            sub.offer(text)

    def close_all(self) -> None:
        for sub in list(self._subs):
            sub.drop("closing")


async def until_first(*jobs: Awaitable[Any]) -> None:
    """Run the jobs (a connection's pumps) until one ends; cancel and reap the others."""
    tasks = [asyncio.ensure_future(j) for j in jobs]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        for t in tasks:
            # a pump ends by its peer going away; that is not an error of ours
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
