"""The bounded queue between the receivers and the filter, and its drop policy.

**Drop policy — drop the oldest whole batches beyond a lag of N epochs.** The queue never holds
more than ``max_lag_epochs`` epochs of event time (the newest queued event's time minus the
oldest queued event's time, µs) nor more than ``max_events`` events. When a new batch would
exceed either bound, whole batches are dropped from the *oldest* end until it fits (the new
batch itself is always kept): the filter then works on the freshest data, and a consumer that
fell behind catches up at once instead of sliding ever later. Every dropped batch and event is
counted (:attr:`BatchQueue.dropped_batches`, :attr:`BatchQueue.dropped_events`), and the next
batch handed out carries the number of events dropped just before it, so the consumer can skip
the epochs they covered.

``block=True`` (a recording replayed as fast as possible: nothing is live, nothing need be
lost) makes :meth:`BatchQueue.put` wait for room instead of dropping.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import NamedTuple

import numpy as np


class EventBatch(NamedTuple):
    """One batch of events as a receiver got it.

    Attributes:
        events: structured ``EVENT_DTYPE`` array, times non-decreasing, µs.
        receive_ns: wall-clock (``time.monotonic_ns``) time it was received, ns.
        dropped_before: events the queue dropped just before this batch (0 normally).
    """

    events: np.ndarray
    receive_ns: int
    dropped_before: int = 0


END = None
"""What :meth:`BatchQueue.get` returns once the stream has ended and the queue is empty."""


class BatchQueue:
    """A bounded FIFO of :class:`EventBatch` with the module's drop policy (thread-safe).

    Args:
        epoch_us: the epoch ``τ``, µs.
        max_lag_epochs: the most event time queued, in epochs (≥ 1).
        max_events: the most events queued (≥ 1).
        block: wait for room instead of dropping.

    Raises:
        ValueError: on a bound below 1.
    """

    def __init__(self, epoch_us: int, max_lag_epochs: float = 8.0, max_events: int = 2_000_000,
                 block: bool = False) -> None:
        if not (max_lag_epochs >= 1):
            raise ValueError(f"max_lag_epochs must be ≥ 1; got {max_lag_epochs!r}")
        if int(max_events) < 1:
            raise ValueError(f"max_events must be ≥ 1; got {max_events!r}")
        self.max_lag_us = float(max_lag_epochs) * int(epoch_us)
        self.max_events = int(max_events)
        self.block = bool(block)
        self._items: deque[EventBatch] = deque()
        self._n = 0
        self._cond = threading.Condition()
        self._closed = False
        self._pending_drop = 0
        self.dropped_batches = 0
        self.dropped_events = 0
        self.received_batches = 0
        self.received_events = 0
        self.first_receive_ns: int | None = None
        self.last_receive_ns: int | None = None
        self.max_queued_events = 0

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    @property
    def queued_events(self) -> int:
        """Events waiting now."""
        with self._cond:
            return self._n

    def _over(self, extra: EventBatch) -> bool:
        if not self._items:
            return False
        if self._n + extra.events.size > self.max_events:
            return True
        return int(extra.events["t"][-1]) - int(self._items[0].events["t"][0]) > self.max_lag_us

    def put(self, batch: EventBatch) -> None:
        """Queues a batch (an empty one is ignored), dropping or waiting per the policy.

        Raises:
            ValueError: when the stream was already closed.
        """
        if batch.events.size == 0:
            return
        with self._cond:
            if self._closed:
                raise ValueError("the stream has ended; no more batches")
            self.received_batches += 1
            self.received_events += int(batch.events.size)
            if self.first_receive_ns is None:
                self.first_receive_ns = int(batch.receive_ns)
            self.last_receive_ns = int(batch.receive_ns)
            if self.block:
                while self._over(batch) and not self._closed:
                    self._cond.wait(0.05)
            else:
                while self._over(batch):
                    old = self._items.popleft()
                    self._n -= old.events.size
                    self.dropped_batches += 1
                    self.dropped_events += int(old.events.size)
                    self._pending_drop += int(old.events.size)
            self._items.append(batch)
            self._n += batch.events.size
            self.max_queued_events = max(self.max_queued_events, self._n)
            self._cond.notify_all()

    def close(self) -> None:
        """Marks the end of the stream: :meth:`get` returns :data:`END` once it is drained."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed

    def get(self, timeout_s: float | None = None) -> EventBatch | None | bool:
        """The oldest batch, waiting up to ``timeout_s`` seconds.

        Returns:
            The batch (with ``dropped_before`` set when events were dropped before it),
            :data:`END` (``None``) after :meth:`close` with nothing left, or ``False`` on a
            timeout.
        """
        deadline = None if timeout_s is None else time.monotonic() + max(0.0, timeout_s)
        with self._cond:
            while not self._items:
                if self._closed:
                    return END
                left = None if deadline is None else deadline - time.monotonic()
                if left is not None and left <= 0:
                    return False
                self._cond.wait(left)
            batch = self._items.popleft()
            self._n -= batch.events.size
            if self._pending_drop:
                batch = batch._replace(dropped_before=self._pending_drop)
                self._pending_drop = 0
            self._cond.notify_all()
            return batch


__all__ = ["END", "BatchQueue", "EventBatch"]
