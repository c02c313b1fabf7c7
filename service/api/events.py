"""Window results from the worker thread to Server-Sent-Events clients on the event loop.

The worker thread calls :meth:`ResultHub.publish`; the result is handed to
the loop with ``loop.call_soon_threadsafe`` (``asyncio.Queue`` is not
thread-safe) and put in each subscriber's bounded queue; a client that does
not keep up loses its oldest undelivered results, never the service's memory.
"""

from __future__ import annotations

import asyncio


class ResultHub:
    def __init__(self, loop: asyncio.AbstractEventLoop, maxsize: int = 256):
        self._loop = loop
        self._maxsize = maxsize
        self._queues: set[asyncio.Queue] = set()
        self.dropped = 0

    def publish(self, result) -> None:
        """From any thread: a :class:`service.worker.WindowResult`."""
        data = result.to_dict()
        try:
            self._loop.call_soon_threadsafe(self._deliver, data)
        except RuntimeError:            # the loop has closed: nobody is listening
            pass

    def _deliver(self, data) -> None:
        for q in self._queues:
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(data)

    def subscribe(self) -> asyncio.Queue:
        q: asyncio.Queue = asyncio.Queue(self._maxsize)
        self._queues.add(q)
        return q

    def unsubscribe(self, q: asyncio.Queue) -> None:
        self._queues.discard(q)

    def close(self) -> None:
        """End every stream (on the loop)."""
        for q in self._queues:
            if q.full():
                q.get_nowait()
            q.put_nowait(None)
